//! `clash report --gif`: an episode as an animated GIF for slides.

use crate::run::{decision_indices, EpisodeLine, RunData};
use crate::MAP_PX_PER_M;
use anyhow::{Context, Result};
use clash_agent::ucm::TraceStep;
use std::path::Path;

/// The frames of `--gif`: the trajectory index each frame ends at.
pub fn gif_frames(e: &EpisodeLine, steps: Option<&Vec<TraceStep>>) -> Vec<usize> {
    let n = e.trajectory.len();
    if n == 0 {
        return Vec::new();
    }
    let mut frames: Vec<usize> = match steps.filter(|s| s.iter().any(|d| d.pose.is_some())) {
        Some(steps) => decision_indices(e, steps).into_iter().flatten().collect(),
        None => (0..n).step_by(4).collect(),
    };
    if frames.last() != Some(&(n - 1)) {
        frames.push(n - 1);
    }
    frames
}

/// Write episode `id` of the run as an animated GIF at `path`: the top-down map with the
/// ground-truth path and the goal, the trajectory growing one frame per decision (per 4
/// actions for runs without a trace). Returns the number of frames.
pub fn write_gif(data: &RunData, data_dir: Option<&Path>, id: u64, path: &Path) -> Result<usize> {
    use image::codecs::gif::{GifEncoder, Repeat};
    let e = data
        .episodes
        .iter()
        .find(|e| e.episode_id == id)
        .with_context(|| format!("episode {id} is not in this run"))?;
    let dir = data_dir.context("--gif needs the run's dataset (run.json's `data`, or --data)")?;
    let split = data.summary.split.as_str();
    let ds = clash_data::Dataset::new(dir);
    let ep = ds
        .split(split)?
        .episodes
        .into_iter()
        .find(|x| x.episode_id == id)
        .with_context(|| format!("episode {id} is not in {} split {split}", dir.display()))?;
    let gt: Vec<[f64; 2]> = ds
        .gt(split)?
        .and_then(|g| g.get(&id.to_string()).cloned())
        .map(|g| g.locations.iter().map(|l| [l[0], l[2]]).collect())
        .unwrap_or_default();
    let library = clash_world::SceneLibrary::new(dir.join("scenes"), Default::default());
    let world = library.get(&ep.scene_id)?;
    let goal = ep.goal_position().map(|g| [g.x, g.z]);
    let base = clash_world::image_io::top_down(&world, None, &gt, goal, MAP_PX_PER_M);
    let traj: Vec<[f64; 2]> = e
        .trajectory
        .iter()
        .map(|p| [p.position[0], p.position[2]])
        .collect();
    let frames = gif_frames(e, data.trace.as_ref().and_then(|t| t.get(&id)));
    let file =
        std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = GifEncoder::new_with_speed(std::io::BufWriter::new(file), 10);
    enc.set_repeat(Repeat::Infinite)?;
    for &k in &frames {
        let mut img = base.clone();
        let lines: Vec<([f64; 2], [f64; 2], [u8; 3])> = traj[..=k]
            .windows(2)
            .map(|w| (w[0], w[1], [31, 119, 180]))
            .collect();
        clash_world::image_io::overlay(
            &mut img,
            &world,
            MAP_PX_PER_M,
            &lines,
            &[(traj[k], 5.0, [0, 0, 0])],
        );
        let rgba = image::DynamicImage::ImageRgb8(img).to_rgba8();
        let delay =
            image::Delay::from_numer_denom_ms(if k + 1 == traj.len() { 1500 } else { 500 }, 1);
        enc.encode_frame(image::Frame::from_parts(rgba, 0, 0, delay))?;
    }
    Ok(frames.len())
}
