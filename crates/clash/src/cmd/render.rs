//! `clash render`: pictures of a scene at a pose (panorama, views, depth, LiDAR, top-down
//! map), with `--pvp` the panoramic visual prompt and with `--hier` the topological map.

use super::render_pvp::write_pvp;
use super::render_topomap::draw_hierarchical;
use crate::dataset::ensure_builtin;
use anyhow::{bail, Context, Result};
use clash_agent::WaypointKind;
use clash_core::{ActionConfig, Environment, GeodesicOracle, Pose, SensorConfig, Vec3};
use clash_world::{image_io, load_scene, SceneLibrary, WorldEnv};
use std::path::PathBuf;
use std::sync::Arc;

#[derive(clap::Args)]
pub struct Args {
    /// Dataset directory (for --scene names and --episode); the built-in default when left out.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Scene name in the dataset (e.g. val_unseen-000), or a path to a scene JSON file.
    #[arg(long)]
    scene: Option<String>,
    /// Agent pose "x,z,heading_deg"; default: the first navigable point near the first room's centre.
    #[arg(long)]
    pose: Option<String>,
    /// Take scene, start pose, goal and gt path from this episode of --split.
    #[arg(long)]
    episode: Option<u64>,
    #[arg(long, default_value = "val_unseen")]
    split: String,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
    /// With --episode: also run the hierarchical oracle agent (LiDAR waypoints, map controller)
    /// and draw its topological map and trajectory (topomap.png, topomap.json).
    #[arg(long)]
    hier: bool,
    /// Width of the equirectangular panorama (height is half).
    #[arg(long, default_value_t = 1024, value_parser = crate::cmd::numeric::at_least_one)]
    pano_width: usize,
    /// Also write the panoramic visual prompt RLMR sees (pvp.png): the 12 views stitched,
    /// this pose's predicted waypoints drawn as g1, g2, …, rear view masked, front outlined.
    #[arg(long)]
    pvp: bool,
    /// Waypoint predictor of --pvp.
    #[arg(long, value_enum, default_value_t = WaypointKind::Lidar)]
    waypoints: WaypointKind,
}

fn parse_pose(s: &str) -> Result<Pose> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--pose `{s}`: expected x,z,heading_deg"))?;
    if v.len() != 3 || v.iter().any(|x| !x.is_finite()) {
        bail!("--pose `{s}`: expected three finite numbers x,z,heading_deg");
    }
    Ok(Pose::new(Vec3::new(v[0], 0.0, v[1]), v[2].to_radians()))
}

pub fn run(a: Args) -> Result<()> {
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let data_dir = match &a.data {
        Some(d) => d.clone(),
        None => ensure_builtin()?,
    };
    let Place {
        library,
        scene_key,
        pose,
        goal,
        gt_path,
    } = place(&a, &data_dir)?;
    let world = library.get(&scene_key)?;
    let pose = match pose {
        Some(p) => p,
        None => {
            let c = world.scene.rooms[0].rect.center();
            let (i, j) = clash_world::geodesic::nearest_free_cell(
                &world.nav,
                glam::DVec2::new(c[0], c[1]),
                5.0,
            )
            .context("the scene has no navigable point")?;
            let p = world.nav.grid.centre(i, j);
            Pose::new(Vec3::new(p.x, 0.0, p.y), 0.0)
        }
    };
    let obs = write_images(&a, &library, &world, &scene_key, pose, goal, gt_path)?;
    if a.pvp {
        write_pvp(&obs, a.waypoints, a.pano_width, &a.out.join("pvp.png"))?;
    }
    if a.hier {
        let id = a.episode.context("--hier needs --episode")?;
        let split = clash_data::Dataset::new(&data_dir).split(&a.split)?;
        let ep = split
            .episodes
            .iter()
            .find(|e| e.episode_id == id)
            .context("episode not found")?;
        draw_hierarchical(&library, &world, ep, goal, &a.out)?;
    }
    println!(
        "scene {} pose [{:.2}, {:.2}] heading {:.0}°: wrote panorama.png, panorama_depth.png, views.png, depth_front.png, lidar.png, topdown.png to {}",
        world.scene.name,
        pose.position.x,
        pose.position.z,
        pose.heading_rad.to_degrees(),
        a.out.display()
    );
    Ok(())
}

/// Where to render: the scene, the pose (`--pose`, else the episode's start, else none
/// yet), and for an episode its goal and ground-truth path.
struct Place {
    library: Arc<SceneLibrary>,
    scene_key: String,
    pose: Option<Pose>,
    goal: Option<[f64; 2]>,
    gt_path: Vec<[f64; 2]>,
}

fn place(a: &Args, data_dir: &std::path::Path) -> Result<Place> {
    let mut goal = None;
    let mut gt_path: Vec<[f64; 2]> = Vec::new();
    let (library, scene_key, pose) = if let Some(id) = a.episode {
        let ds = clash_data::Dataset::new(data_dir);
        let split = ds.split(&a.split)?;
        let ep = split
            .episodes
            .iter()
            .find(|e| e.episode_id == id)
            .with_context(|| format!("episode {id} is not in split {}", a.split))?;
        goal = ep.goal_position().map(|g| [g.x, g.z]);
        if let Some(gt) = ds
            .gt(&a.split)?
            .and_then(|g| g.get(&id.to_string()).cloned())
        {
            gt_path = gt.locations.iter().map(|l| [l[0], l[2]]).collect();
        }
        println!("episode {id}: {}", ep.instruction.instruction_text);
        (
            Arc::new(SceneLibrary::new(
                data_dir.join("scenes"),
                Default::default(),
            )),
            ep.scene_id.clone(),
            Some(ep.start_pose()),
        )
    } else {
        let scene = a
            .scene
            .clone()
            .context("give --scene NAME|FILE or --episode ID")?;
        let path = PathBuf::from(&scene);
        if path.extension().is_some_and(|e| e == "json") && path.is_file() {
            let s = load_scene(&path)?;
            let name = s.name.clone();
            (
                Arc::new(SceneLibrary::from_scenes(vec![s], Default::default())),
                name,
                None,
            )
        } else {
            (
                Arc::new(SceneLibrary::new(
                    data_dir.join("scenes"),
                    Default::default(),
                )),
                scene,
                None,
            )
        }
    };
    let pose = match &a.pose {
        Some(p) => Some(parse_pose(p)?),
        None => pose,
    };
    Ok(Place {
        library,
        scene_key,
        pose,
        goal,
        gt_path,
    })
}

/// The views, the equirectangular panorama and its depth, the front depth, the scan and
/// the top-down map (with the ground-truth path, else the geodesic one to the goal).
fn write_images(
    a: &Args,
    library: &Arc<SceneLibrary>,
    world: &clash_world::World,
    scene_key: &str,
    pose: Pose,
    goal: Option<[f64; 2]>,
    gt_path: Vec<[f64; 2]>,
) -> Result<clash_core::Observation> {
    let mut env = WorldEnv::new(
        library.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    env.place(scene_key, pose)?;
    let obs = env.observe()?;
    let views: Vec<&clash_core::RgbImage> = obs
        .panorama
        .views
        .iter()
        .filter_map(|v| v.rgb.as_ref())
        .collect();
    image_io::save_rgb(
        &image_io::concat_horizontal(&views),
        &a.out.join("views.png"),
    )?;
    let eye = [pose.position.x, 1.25, pose.position.z];
    let (eq, eq_depth) =
        world
            .renderer
            .render_equirect(eye, pose.heading_rad, a.pano_width, a.pano_width / 2);
    image_io::save_rgb(&eq, &a.out.join("panorama.png"))?;
    image_io::save_depth(&eq_depth, 10.0, &a.out.join("panorama_depth.png"))?;
    if let Some(d) = obs.panorama.views.first().and_then(|v| v.depth.as_ref()) {
        image_io::save_depth(d, 10.0, &a.out.join("depth_front.png"))?;
    }
    if let Some(scan) = &obs.lidar {
        image_io::save_lidar(scan, &a.out.join("lidar.png"))?;
    }
    let geo: Vec<[f64; 2]> = match goal {
        Some(g) => env
            .shortest_path(pose.position, Vec3::new(g[0], 0.0, g[1]))?
            .iter()
            .map(|p| [p.x, p.z])
            .collect(),
        None => Vec::new(),
    };
    let path = if gt_path.is_empty() { geo } else { gt_path };
    image_io::save_top_down(
        image_io::top_down(world, Some(pose), &path, goal, 40.0),
        &a.out.join("topdown.png"),
    )?;
    Ok(obs)
}
