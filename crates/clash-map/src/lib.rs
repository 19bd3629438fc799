//! The topological map (ETPNav's `GraphMap`): visited nodes where the agent has been, ghost
//! nodes it has seen as candidates, edges between them, all-pairs shortest paths over the
//! visited graph, and the 7-d position features a planner reads.
//!
//! Rules (ETPNav, [`vlnce_baselines/models/graph_utils.py`](https://github.com/MarSaKi/ETPNav/blob/74c9971ca1a304e4076cb6953121a8ace69f9a5a/vlnce_baselines/models/graph_utils.py)):
//! - the current position localises to the nearest visited node within `loc_noise_m` (0.5 m),
//!   else becomes a new node with id `len(nodes)`; an edge joins it to the node the agent
//!   last left from: the current node, or, after a move to a ghost, the ghost's front it
//!   walked through ([`TopoMap::walked_through`]; ETPNav sets `prev_vp = front_vp`), so that
//!   backtracking never adds a shortcut edge from the decision node;
//! - a candidate that localises to a visited node adds an edge to it;
//! - otherwise (with `merge_ghost`) it merges into the nearest ghost within `loc_noise_m`: its
//!   position joins the ghost's list and the ghost sits at their mean, its feature is summed
//!   and read as the mean, the current node joins the ghost's fronts;
//! - otherwise it becomes a new ghost `g{n}`;
//! - a ghost chosen as the next goal is consumed (deleted); the position the agent reaches
//!   then localises or becomes a visited node at the next update.

use clash_core::{GhostId, Pose, Vec3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapConfig {
    pub loc_noise_m: f64,
    pub merge_ghost: bool,
}

impl Default for MapConfig {
    fn default() -> Self {
        Self {
            loc_noise_m: 0.5,
            merge_ghost: true,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Node {
    pub id: String,
    pub position: Vec3,
    /// Decision step at which the agent first stood here.
    pub step: usize,
    /// The planner's feature of this node (opaque here).
    pub feature: Vec<f32>,
    /// The planner's stop score when the agent stood here (highest wins the final stop).
    pub stop_score: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ghost {
    pub id: GhostId,
    /// Mean of `positions`.
    pub position: Vec3,
    pub positions: Vec<Vec3>,
    /// Sum of the merged features; read as the mean through [`Ghost::feature`].
    pub feature_sum: Vec<f32>,
    pub count: usize,
    /// Visited nodes this ghost was seen from.
    pub fronts: Vec<String>,
}

impl Ghost {
    pub fn feature(&self) -> Vec<f32> {
        self.feature_sum
            .iter()
            .map(|v| v / self.count.max(1) as f32)
            .collect()
    }
}

/// One candidate for [`TopoMap::update`].
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub position: Vec3,
    pub feature: Vec<f32>,
}

/// The map. Ordered maps keep iteration (and so decisions and files) deterministic.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct TopoMap {
    pub config: MapConfig,
    pub nodes: BTreeMap<String, Node>,
    pub ghosts: BTreeMap<GhostId, Ghost>,
    /// Undirected edges between visited nodes, with Euclidean lengths.
    pub edges: BTreeMap<String, BTreeMap<String, f64>>,
    /// Shortest path lengths between visited nodes (all pairs).
    pub shortest: BTreeMap<String, BTreeMap<String, f64>>,
    /// Shortest-path predecessors, for path reconstruction.
    prev: BTreeMap<String, BTreeMap<String, String>>,
    ghost_counter: usize,
    pub current: Option<String>,
    /// Where each candidate of the last [`TopoMap::update`] went, in candidate order (a
    /// planner's local branch maps its candidate logits onto map slots with it).
    #[serde(default)]
    pub last_assignment: Vec<Assigned>,
}

/// The map slot a candidate of the last update went to.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub enum Assigned {
    /// It localised to this visited node (an edge was added).
    Node(String),
    /// It created or merged into this ghost.
    Ghost(GhostId),
}

fn dist(a: Vec3, b: Vec3) -> f64 {
    (a - b).length()
}

impl TopoMap {
    pub fn new(config: MapConfig) -> Self {
        Self {
            config,
            ..Default::default()
        }
    }

    /// Nearest visited node within `loc_noise_m` of `p`.
    pub fn localize(&self, p: Vec3) -> Option<&str> {
        self.nodes
            .values()
            .map(|n| (n.id.as_str(), dist(n.position, p)))
            .filter(|(_, d)| *d <= self.config.loc_noise_m)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(id, _)| id)
    }

    fn add_edge(&mut self, a: &str, b: &str) {
        if a == b {
            return;
        }
        let (pa, pb) = (self.nodes[a].position, self.nodes[b].position);
        let d = dist(pa, pb);
        self.edges
            .entry(a.to_string())
            .or_default()
            .insert(b.to_string(), d);
        self.edges
            .entry(b.to_string())
            .or_default()
            .insert(a.to_string(), d);
    }

    /// Add the agent's current position and the candidates it sees. Returns the current node id.
    pub fn update(
        &mut self,
        position: Vec3,
        step: usize,
        feature: Vec<f32>,
        candidates: &[Candidate],
    ) -> String {
        let prev = self.current.clone();
        let cur = match self.localize(position) {
            Some(id) => id.to_string(),
            None => {
                let id = self.nodes.len().to_string();
                self.nodes.insert(
                    id.clone(),
                    Node {
                        id: id.clone(),
                        position,
                        step,
                        feature,
                        stop_score: None,
                    },
                );
                id
            }
        };
        if let Some(p) = &prev {
            if self.nodes.contains_key(p) {
                self.add_edge(p, &cur);
            }
        }
        self.last_assignment.clear();
        for c in candidates {
            if let Some(node) = self.localize(c.position).map(str::to_string) {
                self.add_edge(&cur, &node);
                self.last_assignment.push(Assigned::Node(node));
                continue;
            }
            let near_ghost = if self.config.merge_ghost {
                self.ghosts
                    .values()
                    .map(|g| (g.id.clone(), dist(g.position, c.position)))
                    .filter(|(_, d)| *d <= self.config.loc_noise_m)
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .map(|(id, _)| id)
            } else {
                None
            };
            match near_ghost {
                Some(gid) => {
                    if let Some(g) = self.ghosts.get_mut(&gid) {
                        g.positions.push(c.position);
                        g.position =
                            g.positions.iter().copied().sum::<Vec3>() / g.positions.len() as f64;
                        if g.feature_sum.len() == c.feature.len() {
                            for (s, v) in g.feature_sum.iter_mut().zip(&c.feature) {
                                *s += v;
                            }
                        }
                        g.count += 1;
                        if !g.fronts.contains(&cur) {
                            g.fronts.push(cur.clone());
                        }
                    }
                    self.last_assignment.push(Assigned::Ghost(gid));
                }
                None => {
                    let id = GhostId::nth(self.ghost_counter);
                    self.ghost_counter += 1;
                    self.last_assignment.push(Assigned::Ghost(id.clone()));
                    self.ghosts.insert(
                        id.clone(),
                        Ghost {
                            id,
                            position: c.position,
                            positions: vec![c.position],
                            feature_sum: c.feature.clone(),
                            count: 1,
                            fronts: vec![cur.clone()],
                        },
                    );
                }
            }
        }
        self.current = Some(cur.clone());
        self.recompute_paths();
        cur
    }

    /// Remove a ghost (it was chosen as the next goal).
    pub fn consume_ghost(&mut self, id: &GhostId) -> Option<Ghost> {
        self.ghosts.remove(id)
    }

    /// The agent walked from the current node back to `front` (a visited node) and on towards
    /// a ghost seen from there: the next [`TopoMap::update`] links the new position to
    /// `front`, not to the node the decision was taken at (ETPNav: `prev_vp = front_vp`).
    pub fn walked_through(&mut self, front: &str) {
        if self.nodes.contains_key(front) {
            self.current = Some(front.to_string());
        }
    }

    /// Store the planner's stop score for a visited node.
    pub fn set_stop_score(&mut self, id: &str, score: f64) {
        if let Some(n) = self.nodes.get_mut(id) {
            n.stop_score = Some(score);
        }
    }

    /// The visited node with the highest stop score. Ties go to the node first reached
    /// latest: one-hot stop scores (a large model's answer taken outright) are 0 on every
    /// node it walked on from, and the earliest-id rule sent such episodes back to the start.
    pub fn best_stop_node(&self) -> Option<&Node> {
        self.nodes
            .values()
            .filter(|n| n.stop_score.is_some())
            .max_by(|a, b| {
                a.stop_score
                    .unwrap_or(f64::MIN)
                    .total_cmp(&b.stop_score.unwrap_or(f64::MIN))
                    .then(a.step.cmp(&b.step))
            })
    }

    /// All-pairs shortest paths over visited nodes (Dijkstra from every node; the graph is small).
    fn recompute_paths(&mut self) {
        self.shortest.clear();
        self.prev.clear();
        let ids: Vec<String> = self.nodes.keys().cloned().collect();
        for s in &ids {
            let mut d: BTreeMap<String, f64> = BTreeMap::new();
            let mut p: BTreeMap<String, String> = BTreeMap::new();
            let mut done: std::collections::BTreeSet<String> = Default::default();
            d.insert(s.clone(), 0.0);
            loop {
                let next = d
                    .iter()
                    .filter(|(k, _)| !done.contains(*k))
                    .min_by(|a, b| a.1.total_cmp(b.1))
                    .map(|(k, v)| (k.clone(), *v));
                let Some((u, du)) = next else { break };
                done.insert(u.clone());
                if let Some(nb) = self.edges.get(&u) {
                    for (v, w) in nb {
                        let cand = du + w;
                        if d.get(v).is_none_or(|&dv| cand < dv - 1e-12) {
                            d.insert(v.clone(), cand);
                            p.insert(v.clone(), u.clone());
                        }
                    }
                }
            }
            self.shortest.insert(s.clone(), d);
            self.prev.insert(s.clone(), p);
        }
    }

    /// Visited nodes from `a` to `b` along the shortest path, both included.
    pub fn path(&self, a: &str, b: &str) -> Option<Vec<String>> {
        let prev = self.prev.get(a)?;
        let mut out = vec![b.to_string()];
        let mut cur = b.to_string();
        while cur != a {
            cur = prev.get(&cur)?.clone();
            out.push(cur.clone());
        }
        out.reverse();
        Some(out)
    }

    pub fn shortest_distance(&self, a: &str, b: &str) -> Option<f64> {
        self.shortest.get(a)?.get(b).copied()
    }

    /// The front of a ghost seen from `cur`: the front minimising d(cur, front) + |front − ghost|,
    /// with that total.
    pub fn ghost_front(&self, cur: &str, ghost: &GhostId) -> Option<(String, f64)> {
        let g = self.ghosts.get(ghost)?;
        g.fronts
            .iter()
            .filter_map(|f| {
                Some((
                    f.clone(),
                    self.shortest_distance(cur, f)? + dist(self.nodes.get(f)?.position, g.position),
                ))
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
    }

    /// ETPNav's 7-d position feature of a node or ghost seen from `pose` at node `cur`:
    /// sin/cos of the relative heading, sin/cos of the elevation, Euclidean distance / 30,
    /// shortest (graph) distance / 30, steps / 10 (for a ghost: path length to its front + 1).
    pub fn position_features(&self, pose: &Pose, cur: &str, target: &str) -> Option<[f32; 7]> {
        let (pos, shortest, steps) = if let Some(n) = self.nodes.get(target) {
            let steps = self.path(cur, target).map(|p| p.len() - 1)?;
            (n.position, self.shortest_distance(cur, target)?, steps)
        } else {
            let g = self.ghosts.get(target)?;
            let (front, total) = self.ghost_front(cur, &g.id)?;
            let steps = self.path(cur, &front).map(|p| p.len())?;
            (g.position, total, steps)
        };
        let d = pos - pose.position;
        let horiz = (d.x * d.x + d.z * d.z).sqrt();
        let heading = clash_core::wrap_angle_rad(
            clash_core::geometry::heading_from_direction(d) - pose.heading_rad,
        );
        let elevation = d.y.atan2(horiz);
        Some([
            heading.sin() as f32,
            heading.cos() as f32,
            elevation.sin() as f32,
            elevation.cos() as f32,
            (d.length() / 30.0) as f32,
            (shortest / 30.0) as f32,
            (steps as f64 / 10.0) as f32,
        ])
    }

    /// The map as pretty JSON (to save and draw an episode's map).
    pub fn to_json(&self) -> serde_json::Result<String> {
        serde_json::to_string_pretty(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn v(x: f64, z: f64) -> Vec3 {
        Vec3::new(x, 0.0, z)
    }
    fn cand(x: f64, z: f64, f: f32) -> Candidate {
        Candidate {
            position: v(x, z),
            feature: vec![f],
        }
    }

    #[test]
    fn candidates_localise_merge_or_create_ghosts() {
        let mut m = TopoMap::new(MapConfig::default());
        let c0 = m.update(
            v(0.0, 0.0),
            0,
            vec![],
            &[
                cand(2.0, 0.0, 1.0),
                cand(0.0, 2.0, 2.0),
                cand(0.2, 0.1, 9.0),
            ],
        );
        assert_eq!(c0, "0");
        // The third candidate lies within 0.5 m of node 0: an edge to itself is skipped, no ghost.
        assert_eq!(m.ghosts.len(), 2);
        assert_eq!(m.ghosts["g0"].fronts, vec!["0".to_string()]);
        // Move to g0's spot: consume it; the new position becomes node 1 with an edge to 0.
        assert!(m.consume_ghost(&GhostId::nth(0)).is_some());
        let c1 = m.update(
            v(2.0, 0.0),
            1,
            vec![],
            &[
                cand(0.3, 2.2, 4.0),
                cand(4.0, 0.0, 5.0),
                cand(0.1, 0.0, 0.0),
            ],
        );
        assert_eq!(c1, "1");
        assert!((m.edges["0"]["1"] - 2.0).abs() < 1e-12);
        // (0.3, 2.2) merges into g1 at (0, 2): mean position, mean feature, both fronts.
        let g1 = &m.ghosts["g1"];
        assert_eq!(g1.count, 2);
        assert!((g1.position - v(0.15, 2.1)).length() < 1e-12);
        assert_eq!(g1.feature(), vec![3.0]);
        assert_eq!(g1.fronts, vec!["0".to_string(), "1".to_string()]);
        // (4, 0) is new: g2. (0.1, 0) localises to node 0: an edge 1–0 (already there).
        assert!(m.ghosts.contains_key("g2"));
        assert_eq!(m.ghosts.len(), 2);
        // Coming back to within 0.5 m of node 0 reuses it.
        let again = m.update(v(0.3, 0.3), 2, vec![], &[]);
        assert_eq!(again, "0");
        assert_eq!(m.nodes.len(), 2);
    }

    #[test]
    fn shortest_paths_fronts_and_position_features() {
        let mut m = TopoMap::new(MapConfig::default());
        m.update(v(0.0, 0.0), 0, vec![], &[cand(3.0, 0.0, 0.0)]);
        m.consume_ghost(&GhostId::nth(0));
        m.update(v(3.0, 0.0), 1, vec![], &[cand(3.0, -4.0, 0.0)]);
        m.consume_ghost(&GhostId::nth(1));
        m.update(v(3.0, -4.0), 2, vec![], &[cand(6.0, -4.0, 0.0)]);
        assert!((m.shortest_distance("0", "2").expect("path") - 7.0).abs() < 1e-12);
        assert_eq!(m.path("0", "2").expect("path"), vec!["0", "1", "2"]);
        // From node 0 facing −z: ghost g2 at (6, −4) via front 2: 7 + 3 = 10 m, steps 3.
        let pose = Pose::new(v(0.0, 0.0), 0.0);
        let (front, total) = m.ghost_front("0", &GhostId::nth(2)).expect("front");
        assert_eq!(front, "2");
        assert!((total - 10.0).abs() < 1e-12);
        let f = m.position_features(&pose, "0", "g2").expect("features");
        let h = clash_core::geometry::heading_from_direction(v(6.0, -4.0));
        assert!((f[0] - h.sin() as f32).abs() < 1e-6 && (f[1] - h.cos() as f32).abs() < 1e-6);
        assert_eq!((f[2], f[3]), (0.0, 1.0));
        assert!((f[4] - (52f64.sqrt() / 30.0) as f32).abs() < 1e-6);
        assert!((f[5] - (10.0 / 30.0) as f32).abs() < 1e-6);
        assert!((f[6] - 0.3).abs() < 1e-6);
        // Visited node 2: shortest 7 m in 2 steps.
        let f2 = m.position_features(&pose, "0", "2").expect("features");
        assert!((f2[5] - (7.0 / 30.0) as f32).abs() < 1e-6 && (f2[6] - 0.2).abs() < 1e-6);
    }

    #[test]
    fn stop_scores_and_json_round_trip() {
        let mut m = TopoMap::new(MapConfig::default());
        m.update(v(0.0, 0.0), 0, vec![1.0], &[cand(3.0, 0.0, 0.5)]);
        m.set_stop_score("0", 0.2);
        m.consume_ghost(&GhostId::nth(0));
        m.update(v(3.0, 0.0), 1, vec![], &[]);
        m.set_stop_score("1", 0.7);
        assert_eq!(m.best_stop_node().map(|n| n.id.as_str()), Some("1"));
        let back: TopoMap = serde_json::from_str(&m.to_json().expect("serialise")).expect("json");
        assert_eq!(back, m);
        // Equal scores: the node reached latest wins, not the start.
        m.set_stop_score("0", 0.0);
        m.set_stop_score("1", 0.0);
        assert_eq!(m.best_stop_node().map(|n| n.id.as_str()), Some("1"));
    }

    #[test]
    fn the_node_after_a_move_links_to_the_front_walked_through() {
        // 0 —— 1 —— 2 in a corridor; from 0 a ghost g0 is seen to the south.
        let mut m = TopoMap::new(MapConfig::default());
        m.update(
            v(0.0, 0.0),
            0,
            vec![],
            &[cand(0.0, 3.0, 0.0), cand(3.0, 0.0, 0.0)],
        );
        m.consume_ghost(&GhostId::nth(1));
        m.update(v(3.0, 0.0), 1, vec![], &[cand(6.0, 0.0, 0.0)]);
        m.consume_ghost(&GhostId::nth(2));
        m.update(v(6.0, 0.0), 2, vec![], &[]);
        // At 2 the agent picks g0: it walks back 2 → 1 → 0 (the front) and then to g0.
        let (front, _) = m.ghost_front("2", &GhostId::nth(0)).expect("front");
        assert_eq!(front, "0");
        m.walked_through(&front);
        m.consume_ghost(&GhostId::nth(0));
        let c = m.update(v(0.0, 3.0), 3, vec![], &[]);
        assert_eq!(c, "3");
        assert!(m.edges["3"].contains_key("0"));
        // No shortcut from the decision node 2 (6 m away, maybe through a wall).
        assert!(!m.edges["3"].contains_key("2"), "{:?}", m.edges["3"]);
        assert!((m.shortest_distance("2", "3").expect("path") - 9.0).abs() < 1e-12);
        // An unknown front changes nothing.
        m.walked_through("nope");
        assert_eq!(m.current.as_deref(), Some("3"));
    }
}
