//! `clash render --hier`: the hierarchical oracle on one episode, and its topological map.

use anyhow::{Context, Result};
use clash_agent::WaypointKind;
use clash_core::{ActionConfig, SensorConfig};
use clash_world::{image_io, SceneLibrary, WorldEnv};
use std::sync::Arc;

/// Run the hierarchical oracle on one episode and draw its topological map.
pub(crate) fn draw_hierarchical(
    library: &Arc<SceneLibrary>,
    world: &clash_world::World,
    ep: &clash_core::Episode,
    goal: Option<[f64; 2]>,
    out: &std::path::Path,
) -> Result<()> {
    use clash_agent::hierarchical::{HierarchicalAgent, OracleHighLevel};
    use clash_agent::Agent;
    let mut env = WorldEnv::new(
        library.clone(),
        SensorConfig::default(),
        ActionConfig::default(),
    );
    let mut rec = clash_eval::Recorder::start(&mut env, ep, ActionConfig::default().max_steps)?;
    let mut agent = HierarchicalAgent::new(
        "oracle-hier[lidar,map]",
        clash_agent::make_predictor(WaypointKind::Lidar, None)?,
        Box::new(OracleHighLevel::default()),
        Box::new(clash_control::map::MapController::default()),
    );
    agent.run_episode(&mut rec, ep, 0)?;
    let trace = rec.finish();
    let map = agent.last_map.clone().unwrap_or_default();
    let px = 40.0;
    let mut img = image_io::top_down(world, None, &[], goal, px);
    let mut lines = Vec::new();
    for (a, nb) in &map.edges {
        for b in nb.keys() {
            if a < b {
                if let (Some(p), Some(q)) = (map.nodes.get(a), map.nodes.get(b)) {
                    lines.push((
                        [p.position.x, p.position.z],
                        [q.position.x, q.position.z],
                        [90, 90, 90],
                    ));
                }
            }
        }
    }
    for w in trace.positions.windows(2) {
        lines.push(([w[0][0], w[0][2]], [w[1][0], w[1][2]], [230, 120, 0]));
    }
    let mut discs: Vec<([f64; 2], f64, [u8; 3])> = map
        .ghosts
        .values()
        .map(|g| ([g.position.x, g.position.z], 4.0, [240, 170, 40]))
        .collect();
    discs.extend(
        map.nodes
            .values()
            .map(|n| ([n.position.x, n.position.z], 5.0, [30, 60, 220])),
    );
    image_io::overlay(&mut img, world, px, &lines, &discs);
    image_io::save_top_down(img, &out.join("topomap.png"))?;
    let path = out.join("topomap.json");
    let json = map
        .to_json()
        .with_context(|| format!("serialising the map for {}", path.display()))?;
    std::fs::write(&path, json).with_context(|| format!("writing {}", path.display()))?;
    println!(
        "hierarchical oracle: {} visited nodes, {} ghosts left, {} steps, final distance {:.2} m; wrote topomap.png and topomap.json",
        map.nodes.len(),
        map.ghosts.len(),
        trace.steps,
        trace.distances.last().copied().unwrap_or(f64::NAN)
    );
    Ok(())
}
