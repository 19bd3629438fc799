//! `clash bench world`: the built-in simulator's rates on one thread.

use anyhow::{Context, Result};
use clash_core::{Action, ActionConfig, Environment, Pose, SensorConfig, Vec3};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use std::sync::Arc;
use std::time::Instant;

/// The benchmarks' house (seed 7) and a navigable start in its first room.
pub(crate) struct BenchScene {
    pub lib: Arc<SceneLibrary>,
    pub name: String,
    pub world: Arc<clash_world::World>,
    pub start: Pose,
}

pub(crate) fn bench_scene() -> Result<BenchScene> {
    let scene = generate_house("bench-000", 7, &HouseConfig::default());
    let name = scene.name.clone();
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get(&name)?;
    let c = world.scene.rooms[0].rect.center();
    let (i, j) =
        clash_world::geodesic::nearest_free_cell(&world.nav, glam::DVec2::new(c[0], c[1]), 5.0)
            .context("no navigable point")?;
    let p = world.nav.grid.centre(i, j);
    Ok(BenchScene {
        lib,
        name,
        world,
        start: Pose::new(Vec3::new(p.x, 0.0, p.y), 0.0),
    })
}

/// Calls of `f` per second over `seconds`, after one warm-up call.
fn rate(seconds: f64, mut f: impl FnMut() -> Result<()>) -> Result<(f64, usize)> {
    // Warm up once, then count calls for `seconds`.
    f()?;
    let t = Instant::now();
    let mut n = 0;
    while t.elapsed().as_secs_f64() < seconds {
        f()?;
        n += 1;
    }
    Ok((n as f64 / t.elapsed().as_secs_f64(), n))
}

/// A rate's label, calls per second, and calls timed.
type RateRow = (String, f64, usize);

pub fn world(seconds: f64) -> Result<()> {
    let BenchScene {
        lib,
        name,
        world,
        start,
    } = bench_scene()?;
    let c = world.scene.rooms[0].rect.center();
    let mut rows: Vec<RateRow> = Vec::new();

    let mut env = WorldEnv::new(
        lib.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    env.place(&name, start)?;
    let mut k = 0u64;
    let (r, n) = rate(seconds, || {
        k = k
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let a = match (k >> 33) % 4 {
            0 | 1 => Action::MoveForward,
            2 => Action::TurnLeft,
            _ => Action::TurnRight,
        };
        env.step(a)?;
        Ok(())
    })?;
    rows.push(("steps/s (move + turn, sliding)".into(), r, n));
    rows.extend(panorama_rates(&lib, &name, start, seconds)?);
    let env2 = {
        let mut e = WorldEnv::new(
            lib.clone(),
            SensorConfig::default(),
            ActionConfig::default(),
        );
        e.place(&name, start)?;
        e
    };
    let (r, n) = rate(seconds, || {
        env2.render_lidar()?;
        Ok(())
    })?;
    rows.push(("LiDAR scans/s (360 rays)".into(), r, n));
    let far = world
        .scene
        .rooms
        .last()
        .map(|r| r.rect.center())
        .unwrap_or(c);
    let (r, n) = rate(seconds, || {
        clash_world::geodesic::DistanceField::compute(&world.nav, glam::DVec2::new(far[0], far[1]))
            .context("no field")?;
        Ok(())
    })?;
    rows.push((
        format!(
            "distance fields/s ({}×{} grid)",
            world.nav.grid.nx, world.nav.grid.nz
        ),
        r,
        n,
    ));

    println!("| measurement (one thread unless said) | rate | samples |\n|---|---:|---:|");
    for (label, r, n) in rows {
        println!("| {label} | {r:.1} | {n} |");
    }
    Ok(())
}

/// Panoramas per second at the default and a small resolution, on one thread and with the
/// views in parallel.
fn panorama_rates(
    lib: &Arc<SceneLibrary>,
    name: &str,
    start: Pose,
    seconds: f64,
) -> Result<Vec<RateRow>> {
    let mut rows = Vec::new();
    let one = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .context("thread pool")?;
    for (label, rgb, depth) in [
        ("default: RGB 224², depth 256²", 224, 256),
        ("small: RGB 64², depth 64²", 64, 64),
    ] {
        let sensors = SensorConfig {
            rgb_size_px: rgb,
            depth_size_px: depth,
            ..Default::default()
        };
        let mut env = WorldEnv::new(lib.clone(), sensors, ActionConfig::default());
        env.place(name, start)?;
        let (r, n) = one.install(|| {
            rate(seconds, || {
                env.render_panorama()?;
                Ok(())
            })
        })?;
        rows.push((format!("panoramas/s, 12 views, {label}"), r, n));
        let (r, n) = rate(seconds, || {
            env.render_panorama()?;
            Ok(())
        })?;
        rows.push((
            format!(
                "panoramas/s, 12 views, {label}, views in parallel on {} threads",
                rayon::current_num_threads()
            ),
            r,
            n,
        ));
    }
    Ok(rows)
}
