//! RSMP network behaviour: shapes, masking, fusion, causal switches, checkpoint round trips.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clash_rsmp::checkpoint::load_module;
use clash_rsmp::init::{initialise, WeightInit};
use clash_rsmp::sample::{collate, CandSlot, NodeSlot, PlanSlot};
use clash_rsmp::{
    CandidateLogits, CausalConfig, DecisionSample, Dictionaries, Rsmp, RsmpConfig, TextStates,
    VisualBackdoorAt,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::f64::consts::FRAC_PI_2;
use std::sync::Arc;

const VIEW_DIM: usize = 20;
const TEXT_DIM: usize = 16;

fn small_config() -> RsmpConfig {
    let mut c = RsmpConfig::tiny(VIEW_DIM, TEXT_DIM);
    c.hidden = 32;
    c.intermediate = 64;
    c.causal.frontdoor_clusters = 5;
    c
}

fn randv(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
    (0..n).map(|_| rng.gen_range(-1.0f32..1.0)).collect()
}

/// `visited` visited nodes then `ghosts` ghosts; candidate i goes to ghost i (if any), the last
/// candidate leads back to a visited node.
fn sample(seed: u64, visited: usize, ghosts: usize, tokens: usize) -> DecisionSample {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut nodes = Vec::new();
    let mut slot_ids = vec![PlanSlot::Stop];
    for i in 0..visited {
        nodes.push(NodeSlot {
            feature: randv(&mut rng, VIEW_DIM),
            ghost: false,
            step: i as u32 + 1,
            pos: [0.1; 7],
        });
        slot_ids.push(PlanSlot::Visited(i.to_string()));
    }
    for g in 0..ghosts {
        let mut pos = [0f32; 7];
        pos.copy_from_slice(&randv(&mut rng, 7));
        nodes.push(NodeSlot {
            feature: randv(&mut rng, VIEW_DIM),
            ghost: true,
            step: 0,
            pos,
        });
        slot_ids.push(PlanSlot::Ghost(clash_core::GhostId::nth(g)));
    }
    let mut cands = Vec::new();
    for g in 0..ghosts {
        cands.push(CandSlot {
            interp: clash_rsmp::sample::heading_weights(g as f64 * 0.7, 12),
            pos: [0.3, 0.9, 0.5, 0.3, 0.9, 0.0, 1.0, 0.1, 0.2, 0.1],
            node: Some(visited + g),
            back: false,
        });
    }
    cands.push(CandSlot {
        interp: clash_rsmp::sample::heading_weights(3.0, 12),
        pos: [0.1, -0.99, 0.6, 0.1, -0.99, 0.0, 1.0, 0.1, 0.1, 0.1],
        node: None,
        back: true,
    });
    let n = nodes.len() + 1;
    DecisionSample {
        text: Arc::new(TextStates {
            data: randv(&mut rng, tokens * TEXT_DIM),
            len: tokens,
            dim: TEXT_DIM,
        }),
        views: randv(&mut rng, 12 * VIEW_DIM),
        cands,
        nodes,
        pair_dist: (0..n * n).map(|k| ((k % 7) as f32) * 0.1).collect(),
        slot_ids,
        start_pos: [0.0, 1.0, 0.0, 1.0, 0.1, 0.1, 0.2],
        label: None,
        weight: 1.0,
    }
}

fn dicts(cfg: &RsmpConfig, seed: u64) -> Dictionaries {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dev = Device::Cpu;
    let t = |rng: &mut ChaCha8Rng, r: usize, c: usize| {
        Tensor::from_vec(randv(rng, r * c), (r, c), &dev).expect("tensor")
    };
    let k = cfg.causal.frontdoor_clusters;
    Dictionaries {
        text_backdoor: t(&mut rng, 6, cfg.text_dim),
        visual_backdoor: t(&mut rng, 9, cfg.view_dim),
        text_frontdoor: t(&mut rng, k, cfg.text_dim),
        view_frontdoor: t(&mut rng, k, cfg.view_dim),
        node_frontdoor: t(&mut rng, k, cfg.view_dim),
        text_backdoor_prior: None,
        visual_backdoor_prior: None,
        text_backdoor_is_landmark: None,
    }
}

/// A network with candle's layer defaults (drawn from an unseeded generator): the structural
/// tests hold for any draw, and these weights are large enough that every switch shows.
fn model(cfg: &RsmpConfig) -> (VarMap, Rsmp) {
    let vm = VarMap::new();
    let m = Rsmp::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    (vm, m)
}

/// A network to train, with seeded weights (BERT's initialisation, the trainer's default).
/// From candle's unseeded defaults the training tests passed or failed by the draw: the turn
/// test held out 38 and 47 of 64 in 2 of 12 runs; from this initialisation 63–64 of 64 on
/// each of 6 seeds. Dropout still draws from candle's generator.
fn model_to_train(cfg: &RsmpConfig) -> (VarMap, Rsmp) {
    let (vm, m) = model(cfg);
    initialise(&vm, WeightInit::Bert, 0).expect("init");
    (vm, m)
}

fn logits(m: &Rsmp, d: &Dictionaries, samples: &[&DecisionSample]) -> Vec<Vec<f32>> {
    let b = collate(samples, 12, VIEW_DIM, TEXT_DIM).expect("collate");
    m.forward(&b, d, false)
        .expect("forward")
        .fused
        .to_vec2::<f32>()
        .expect("vec")
}

/// `steps` AdamW steps (lr 1e-3) on `loss(true)` (dropout on); the loss without dropout
/// before and after.
fn fit(vm: &VarMap, steps: usize, loss: impl Fn(bool) -> Tensor) -> (f32, f32) {
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};
    let mut opt = AdamW::new(
        vm.all_vars(),
        ParamsAdamW {
            lr: 1e-3,
            ..Default::default()
        },
    )
    .expect("opt");
    let first = loss(false).to_scalar::<f32>().expect("loss");
    for _ in 0..steps {
        opt.backward_step(&loss(true)).expect("step");
    }
    (first, loss(false).to_scalar::<f32>().expect("loss"))
}

fn max_abs_diff(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
    a.iter()
        .flatten()
        .zip(b.iter().flatten())
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn shapes_and_masking_of_visited_and_padded_slots() {
    let cfg = small_config();
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 1);
    // Different sizes in one batch: the small one is padded (text, candidates, nodes).
    let a = sample(1, 2, 4, 7);
    let b = sample(2, 1, 2, 3);
    let batch = collate(&[&a, &b], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let out = m.forward(&batch, &d, false).expect("forward");
    assert_eq!(out.fused.dims(), &[2, 7]);
    assert_eq!(out.global.dims(), &[2, 7]);
    assert_eq!(out.local.dims(), &[2, 7]);
    assert_eq!(out.fusion_weight.dims(), &[2]);
    let p = candle_nn::ops::softmax_last_dim(&out.fused)
        .expect("softmax")
        .to_vec2::<f32>()
        .expect("vec");
    // a: slots stop, 0, 1 (visited), g0..g3.
    assert_eq!(p[0][1], 0.0);
    assert_eq!(p[0][2], 0.0);
    assert!(p[0][3..].iter().all(|&x| x > 0.0));
    // b: stop, 0 (visited), g0, g1, then 3 padded slots.
    assert_eq!(p[1][1], 0.0);
    assert!(p[1][4..].iter().all(|&x| x == 0.0), "{:?}", p[1]);
    for row in &p {
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
    }
    // Padding does not change a sample's logits.
    let alone = logits(&m, &d, &[&b]);
    let together = logits(&m, &d, &[&a, &b]);
    for j in 0..4 {
        assert!(
            (alone[0][j] - together[1][j]).abs() < 1e-4,
            "{alone:?} vs {together:?}"
        );
    }
    let w = out.fusion_weight.to_vec1::<f32>().expect("w");
    assert!(w.iter().all(|&x| x > 0.0 && x < 1.0));
}

#[test]
fn fusion_weight_moves_the_output_between_the_branches() {
    let cfg = small_config();
    let (vm, m) = model(&cfg);
    let d = dicts(&cfg, 2);
    let s = sample(3, 2, 3, 5);
    let b = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let set_bias = |v: f32| {
        let data = vm.data().lock().expect("lock");
        let bias = data.get("fuse.bias").expect("fuse.bias");
        bias.set(&Tensor::new(&[v], &Device::Cpu).expect("t"))
            .expect("set");
        let w = data.get("fuse.weight").expect("fuse.weight");
        w.set(&w.zeros_like().expect("z")).expect("set");
    };
    set_bias(40.0); // w ≈ 1: all local
    let out = m.forward(&b, &d, false).expect("forward");
    let f = out.fused.to_vec2::<f32>().expect("v");
    let l = out.local.to_vec2::<f32>().expect("v");
    for j in [0, 3, 4, 5] {
        assert!((f[0][j] - l[0][j]).abs() < 1e-4);
    }
    set_bias(-40.0); // w ≈ 0: all global
    let out = m.forward(&b, &d, false).expect("forward");
    let f2 = out.fused.to_vec2::<f32>().expect("v");
    let g = out.global.to_vec2::<f32>().expect("v");
    for j in [0, 3, 4, 5] {
        assert!((f2[0][j] - g[0][j]).abs() < 1e-4);
    }
    assert!(max_abs_diff(&f, &f2) > 1e-3);
}

/// CLASH's way-back rule: a ghost not seen from the current node gets no local term, however
/// many candidates lead back to visited nodes (DUET gave it their summed logits).
#[test]
fn unseen_ghosts_get_no_local_term_whatever_the_way_backs() {
    let cfg = small_config();
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 2);
    let s = sample(3, 2, 3, 5);
    let local_of = |s: &DecisionSample| {
        let b = collate(&[s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
        m.forward(&b, &d, false)
            .expect("forward")
            .local
            .to_vec2::<f32>()
            .expect("v")
            .remove(0)
    };
    // Slots: stop, 0, 1 (visited), g0, g1, g2. Drop g0's and g1's candidates.
    let mut s2 = s.clone();
    s2.cands.drain(0..2);
    let l2 = local_of(&s2);
    assert_eq!((l2[3], l2[4]), (0.0, 0.0), "{l2:?}");
    assert!(
        l2[5].abs() > 1e-6,
        "a seen ghost keeps its local logit: {l2:?}"
    );
    // Three more ways back: the unseen ghosts still get nothing.
    let mut s3 = s2.clone();
    for _ in 0..3 {
        s3.cands.push(s3.cands.last().expect("way back").clone());
    }
    let l3 = local_of(&s3);
    assert_eq!((l3[3], l3[4]), (0.0, 0.0), "{l3:?}");
}

/// `--revert way-back` (for measuring fix 1) restores DUET's rule: every ghost not seen from
/// here gets the sum of the way-back candidates' local logits, once per way back.
#[test]
fn reverted_way_back_rule_gives_unseen_ghosts_the_way_back_sum() {
    let mut cfg = small_config();
    cfg.reverted.duet_way_back = true;
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 2);
    let mut s = sample(3, 2, 3, 5);
    // Slots: stop, 0, 1 (visited), g0, g1, g2; g0's and g1's candidates dropped, and three
    // more ways back.
    s.cands.drain(0..2);
    for _ in 0..3 {
        s.cands.push(s.cands.last().expect("way back").clone());
    }
    let b = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let out = m.forward(&b, &d, false).expect("forward");
    let local = out.local.to_vec2::<f32>().expect("v").remove(0);
    let tokens = out.local_tokens.to_vec2::<f32>().expect("v").remove(0);
    let backs: Vec<usize> = (0..s.cands.len()).filter(|&c| s.cands[c].back).collect();
    assert_eq!(
        backs.len(),
        4,
        "{:?}",
        s.cands.iter().map(|c| c.back).collect::<Vec<_>>()
    );
    let sum: f32 = backs.iter().map(|&c| tokens[1 + c]).sum();
    assert!(sum.abs() > 1e-4, "way-back logits {tokens:?}");
    for slot in [3, 4] {
        assert!(
            (local[slot] - sum).abs() < 1e-4,
            "slot {slot}: {local:?} vs sum {sum}"
        );
    }
    // The seen ghost keeps the mean of its own candidates, no way-back term.
    let seen: Vec<usize> = (0..s.cands.len()).filter(|&c| !s.cands[c].back).collect();
    let mean = seen.iter().map(|&c| tokens[1 + c]).sum::<f32>() / seen.len() as f32;
    assert!((local[5] - mean).abs() < 1e-4, "{local:?} vs mean {mean}");
}

/// A ghost reached by two candidates takes their mean local logit, or with
/// `candidate_logits: sum` (CLASH's released code) their sum.
#[test]
fn a_ghost_takes_the_mean_or_the_sum_of_its_candidates_logits() {
    for rule in [CandidateLogits::Mean, CandidateLogits::Sum] {
        let mut cfg = small_config();
        cfg.candidate_logits = rule;
        let (_vm, m) = model(&cfg);
        let d = dicts(&cfg, 2);
        let mut s = sample(3, 1, 2, 5);
        // Slots: stop, 0 (visited), g0, g1; a second candidate to g0 at another heading.
        let mut twin = s.cands[0].clone();
        twin.interp = clash_rsmp::sample::heading_weights(2.0, 12);
        s.cands.push(twin);
        let b = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
        let out = m.forward(&b, &d, false).expect("forward");
        let local = out.local.to_vec2::<f32>().expect("v").remove(0);
        let tokens = out.local_tokens.to_vec2::<f32>().expect("v").remove(0);
        let to_g0: Vec<f32> = (0..s.cands.len())
            .filter(|&c| s.cands[c].node == s.cands[0].node)
            .map(|c| tokens[1 + c])
            .collect();
        assert_eq!(to_g0.len(), 2);
        let sum: f32 = to_g0.iter().sum();
        let want = match rule {
            CandidateLogits::Mean => sum / 2.0,
            CandidateLogits::Sum => sum,
        };
        assert!(
            (local[2] - want).abs() < 1e-4,
            "{rule:?}: {local:?} vs {want}"
        );
    }
}

/// `--revert candidate-position` (fix 7) makes the candidates' graph position features
/// (their 7 last position entries) invisible to the network; with the fix they count.
#[test]
fn reverted_candidate_position_ignores_the_graph_features() {
    let run = |reverted: bool| {
        let mut cfg = small_config();
        cfg.reverted.no_candidate_graph_position = reverted;
        let (_vm, m) = model(&cfg);
        let d = dicts(&cfg, 4);
        let s = sample(5, 2, 3, 5);
        let mut moved = s.clone();
        for v in &mut moved.cands[0].pos[3..] {
            *v += 0.5;
        }
        let toks = |s: &DecisionSample| {
            let b = collate(&[s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
            m.forward(&b, &d, false)
                .expect("forward")
                .local_tokens
                .to_vec2::<f32>()
                .expect("v")
        };
        max_abs_diff(&toks(&s), &toks(&moved))
    };
    assert!(
        run(false) > 1e-4,
        "with the fix the graph features change the logits"
    );
    assert_eq!(run(true), 0.0, "reverted, they are not read");
}

/// Candidate tokens carry a navigation type: the same candidate read as a way back instead of
/// a ghost candidate scores differently, and the type rows are trained.
#[test]
fn the_nav_type_embedding_marks_ghost_candidates_and_ways_back() {
    let cfg = small_config();
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 7);
    let s = sample(8, 2, 3, 5);
    let toks = |s: &DecisionSample| {
        let b = collate(&[s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
        assert_eq!(
            b.cand_type.to_vec2::<u32>().expect("types")[0],
            s.cands
                .iter()
                .map(|c| if c.back { 2 } else { 1 })
                .collect::<Vec<u32>>()
        );
        m.forward(&b, &d, false)
            .expect("forward")
            .local_tokens
            .to_vec2::<f32>()
            .expect("v")
            .remove(0)
    };
    let a = toks(&s);
    let mut flipped = s.clone();
    flipped.cands[0].back = true;
    flipped.cands[0].node = None;
    let b = toks(&flipped);
    assert!((a[1] - b[1]).abs() > 1e-5, "{a:?} vs {b:?}");
    assert_eq!(a.len(), 1 + s.cands.len());
}

/// The local loss reads the teacher's candidate, and is skipped where the teacher's ghost is
/// not seen from here.
#[test]
fn local_labels_follow_the_teachers_ghost_and_skip_unseen_ones() {
    let mut s = sample(9, 2, 3, 4);
    // Slots: stop, 0, 1, g0 (slot 3), g1, g2; candidate i → ghost i.
    s.label = Some(0);
    assert_eq!(s.local_label(), Some(0));
    s.label = Some(4);
    assert_eq!(s.local_label(), Some(2));
    s.cands.remove(1);
    assert_eq!(s.local_label(), None);
    s.label = None;
    assert_eq!(s.local_label(), None);
    assert!(clash_rsmp::sample::targets(&[&s]).is_err());
    // Weighted losses: a skipped local label contributes nothing.
    let cfg = small_config();
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 3);
    let mut a = sample(10, 2, 3, 4);
    a.label = Some(4);
    let mut b = a.clone();
    b.cands.remove(1);
    let refs = [&a, &b];
    let batch = collate(&refs, 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let t = clash_rsmp::sample::targets(&refs).expect("targets");
    assert_eq!(t.local_valid.to_vec1::<f32>().expect("v"), vec![1.0, 0.0]);
    let out = m.forward(&batch, &d, false).expect("forward");
    let l = m.losses(&out, &batch, &t).expect("losses");
    let only_a = {
        let batch = collate(&[&a], 12, VIEW_DIM, TEXT_DIM).expect("collate");
        let t = clash_rsmp::sample::targets(&[&a]).expect("targets");
        let out = m.forward(&batch, &d, false).expect("forward");
        m.losses(&out, &batch, &t).expect("losses")
    };
    let v = |t: &Tensor| t.to_scalar::<f32>().expect("s");
    assert!((v(&l.local) - v(&only_a.local)).abs() < 1e-4);
    let sum = v(&l.fused) + v(&l.global) + v(&l.local);
    assert!((v(&l.total) - sum).abs() < 1e-4);
    // Independent check of the fused term: −log softmax at the label, averaged.
    let f = out.fused.to_vec2::<f32>().expect("v");
    let ce = |row: &[f32], k: usize| {
        let mx = row.iter().cloned().fold(f32::MIN, f32::max);
        let z: f32 = row.iter().map(|x| (x - mx).exp()).sum();
        -(row[k] - mx - z.ln())
    };
    let want = (ce(&f[0], 4) + ce(&f[1], 4)) / 2.0;
    assert!(
        (v(&l.fused) - want).abs() < 1e-4,
        "{} vs {want}",
        v(&l.fused)
    );
}

/// Every gate of `causal.gated` set to `value` (weights 0, biases ±1e4: σ is exactly 0 or 1).
fn set_gates(vm: &VarMap, open: bool) {
    let data = vm.data().lock().expect("vars");
    let mut n = 0;
    for (name, var) in data.iter().filter(|(k, _)| k.starts_with("gate.")) {
        let t = var.as_tensor();
        let v = if !name.ends_with("bias") {
            0.0
        } else if open {
            1e4
        } else {
            -1e4
        };
        var.set(&t.ones_like().expect("ones").affine(0.0, v).expect("fill"))
            .expect("set");
        n += 1;
    }
    assert_eq!(n, 8, "four gates, a weight and a bias each");
}

/// A closed gate leaves its module's input as it was: with every gate closed the network
/// gives what the same weights give with the causal modules switched off; open, what they
/// give with the modules chained as before the gates (text back-door and front-door then
/// sum instead of chaining, so only the visual and map modules are compared there).
#[test]
fn closed_gates_leave_the_features_unchanged() {
    let mut cfg = small_config();
    cfg.causal.gated = true;
    let (vm, gated) = model(&cfg);
    let d = dicts(&cfg, 3);
    let s = sample(4, 1, 3, 6);
    let same_weights = |c: &RsmpConfig| {
        Rsmp::new(c, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model")
    };
    let mut off = cfg.clone();
    off.causal = CausalConfig::all(false);
    let base = logits(&same_weights(&off), &d, &[&s]);
    assert!(
        max_abs_diff(&logits(&gated, &d, &[&s]), &base) > 1e-4,
        "the gates do nothing at 0.5"
    );
    set_gates(&vm, false);
    assert_eq!(
        logits(&gated, &d, &[&s]),
        base,
        "closed gates changed the output"
    );
    // Open, with the text modules off: the ungated network with the same modules.
    set_gates(&vm, true);
    let mut no_text = cfg.clone();
    no_text.causal.text_backdoor = false;
    let mut chained = no_text.clone();
    chained.causal.gated = false;
    // The text front-door stays on in both and is summed with nothing: the same module.
    let diff = max_abs_diff(
        &logits(&same_weights(&no_text), &d, &[&s]),
        &logits(&same_weights(&chained), &d, &[&s]),
    );
    assert!(
        diff < 1e-4,
        "open gates differ from the chained modules by {diff}"
    );
    // Old configs (no `gated` field) load as ungated.
    let mut json = serde_json::to_value(small_config()).expect("json");
    json["causal"]
        .as_object_mut()
        .expect("causal")
        .remove("gated");
    let old: RsmpConfig = serde_json::from_value(json).expect("old config");
    assert!(!old.causal.gated);
}

/// CLASH's split text back-door: with the gate open and the front-door off, the instruction
/// states are the direction attention's output over the direction rows plus the landmark
/// attention's over the landmark rows (the same weights run as two back-doors by hand, on
/// the rows the test picks from the mask); moving a row to the other kind changes them; a
/// missing or one-kind mask is an error naming it; an unsplit config reads as before.
#[test]
fn the_split_text_back_door_sums_a_direction_and_a_landmark_attention() {
    use clash_rsmp::layers::BackDoor;
    let dev = Device::Cpu;
    let mut cfg = small_config();
    cfg.causal.gated = true;
    cfg.causal.split_text_backdoor = true;
    cfg.causal.frontdoor = false;
    let (vm, m) = model(&cfg);
    set_gates(&vm, true);
    let kinds = vec![0f32, 1.0, 0.0, 0.0, 1.0, 1.0];
    let mask = |k: &[f32]| Some(Tensor::from_vec(k.to_vec(), k.len(), &dev).expect("mask"));
    let d = Dictionaries {
        text_backdoor_is_landmark: mask(&kinds),
        ..dicts(&cfg, 3)
    };
    d.check_complete(&cfg).expect("a valid split dictionary");
    let s = sample(5, 1, 2, 7);
    let b = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let memory = |net: &Rsmp, d: &Dictionaries| {
        net.instruction_memory(&b.text, &b.text_mask, d, false)
            .expect("memory")
            .states
    };
    let split = memory(&m, &d);

    // By hand: the projected states (the causal modules off), then the two attentions.
    let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
    let mut off = cfg.clone();
    off.causal = CausalConfig::all(false);
    let plain = memory(&Rsmp::new(&off, vb.clone()).expect("model"), &d);
    let (h, nh) = (cfg.hidden, cfg.heads);
    let direction = BackDoor::new(h, TEXT_DIM, nh, vb.pp("text_backdoor")).expect("module");
    let landmark = BackDoor::new(h, TEXT_DIM, nh, vb.pp("text_backdoor_landmark")).expect("module");
    let rows = |want: f32| {
        let idx: Vec<u32> = (0..kinds.len() as u32)
            .filter(|&i| kinds[i as usize] == want)
            .collect();
        d.text_backdoor
            .index_select(&Tensor::new(idx.as_slice(), &dev).expect("idx"), 0)
            .expect("rows")
    };
    let by_hand = (direction
        .forward(&plain, &rows(0.0), None)
        .expect("direction")
        + landmark
            .forward(&plain, &rows(1.0), None)
            .expect("landmark"))
    .expect("sum");
    let diff = (split.clone() - by_hand)
        .expect("diff")
        .abs()
        .expect("abs")
        .max_all()
        .expect("max")
        .to_scalar::<f32>()
        .expect("scalar");
    assert!(
        diff < 1e-5,
        "split states differ from the two attentions by {diff}"
    );

    let mut moved = kinds.clone();
    moved[0] = 1.0;
    let other = memory(
        &m,
        &Dictionaries {
            text_backdoor_is_landmark: mask(&moved),
            ..d.clone()
        },
    );
    let moved_diff = (split - other)
        .expect("diff")
        .abs()
        .expect("abs")
        .max_all()
        .expect("max")
        .to_scalar::<f32>()
        .expect("scalar");
    assert!(moved_diff > 1e-4, "a row's kind did not matter");

    let none = Dictionaries {
        text_backdoor_is_landmark: None,
        ..d.clone()
    };
    none.check(&cfg)
        .expect("a trainer may still build the mask");
    let e = none
        .check_complete(&cfg)
        .expect_err("missing mask")
        .to_string();
    assert!(
        e.contains("text_backdoor_is_landmark") && e.contains("contextual"),
        "{e}"
    );
    for bad in [
        vec![1f32; 6],
        vec![0f32, 1.0, 0.5, 0.0, 1.0, 1.0],
        vec![0f32, 1.0],
    ] {
        let e = Dictionaries {
            text_backdoor_is_landmark: mask(&bad),
            ..d.clone()
        }
        .check(&cfg)
        .expect_err("a bad mask")
        .to_string();
        assert!(e.contains("text_backdoor_is_landmark"), "{e}");
    }
    let mut ungated = cfg.clone();
    ungated.causal.gated = false;
    assert!(
        ungated.validate().is_err(),
        "the split needs the gate it sums before"
    );
    let json = serde_json::to_value(small_config()).expect("json");
    assert!(
        json["causal"].get("split_text_backdoor").is_none(),
        "written only when on"
    );
}

/// GOAT's prior P(z) on the text back-door: a uniform one is the same as none (a constant on
/// every logit leaves the softmax unchanged), a skewed one changes the output, and one of the
/// wrong length or with a zero is rejected by name.
#[test]
fn a_uniform_text_prior_changes_nothing_and_a_skewed_one_does() {
    let cfg = small_config();
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 3);
    let s = [sample(1, 2, 3, 7), sample(2, 1, 2, 5)];
    let refs: Vec<&DecisionSample> = s.iter().collect();
    let with = |p: Vec<f32>| Dictionaries {
        text_backdoor_prior: Some(Tensor::from_vec(p.clone(), p.len(), &Device::Cpu).expect("t")),
        ..d.clone()
    };
    let none = logits(&m, &d, &refs);
    let uniform = logits(&m, &with(vec![1.0 / 6.0; 6]), &refs);
    assert!(
        max_abs_diff(&none, &uniform) < 1e-5,
        "{}",
        max_abs_diff(&none, &uniform)
    );
    let skewed = logits(&m, &with(vec![0.9, 0.02, 0.02, 0.02, 0.02, 0.02]), &refs);
    assert!(max_abs_diff(&none, &skewed) > 1e-3, "the prior did nothing");
    for bad in [vec![0.5; 5], vec![0.5, 0.5, 0.0, 0.0, 0.0, 0.0]] {
        let e = with(bad).check(&cfg).expect_err("a bad prior").to_string();
        assert!(e.contains("text_backdoor_prior"), "{e}");
    }
}

/// CLASH's visual back-door on the views: the prior weighs the room prototypes (a prior on
/// one room is that room's prototype alone), the module changes the output, and a config
/// without the field is the panorama back-door, written without it.
#[test]
fn the_views_back_door_takes_the_prior_weighted_room_prototype() {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let bd =
        clash_rsmp::layers::ViewBackDoor::new(8, 5, VarBuilder::from_varmap(&vm, DType::F32, &dev))
            .expect("module");
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let e = Tensor::from_vec(randv(&mut rng, 2 * 3 * 8), (2, 3, 8), &dev).expect("e");
    let dict = Tensor::from_vec(randv(&mut rng, 4 * 5), (4, 5), &dev).expect("dict");
    let one_hot = Tensor::from_vec(vec![0.0f32, 0.0, 1.0, 0.0], 4, &dev).expect("prior");
    let alone = Tensor::from_vec(vec![1.0f32], 1, &dev).expect("prior");
    let a = bd.forward(&e, &dict, &one_hot).expect("forward");
    let b = bd
        .forward(&e, &dict.narrow(0, 2, 1).expect("row"), &alone)
        .expect("forward");
    let diff = (a - b)
        .expect("diff")
        .abs()
        .expect("abs")
        .max_all()
        .expect("max");
    assert!(diff.to_scalar::<f32>().expect("scalar") < 1e-5);

    let mut cfg = small_config();
    cfg.causal.visual_backdoor_at = VisualBackdoorAt::Views;
    let (_vm, m) = model(&cfg);
    let d = dicts(&cfg, 2);
    let s = sample(3, 1, 2, 6);
    let on = logits(&m, &d, &[&s]);
    let mut off_cfg = cfg.clone();
    off_cfg.causal.visual_backdoor = false;
    let off = Rsmp::new(
        &off_cfg,
        VarBuilder::from_varmap(&_vm, DType::F32, &Device::Cpu),
    )
    .expect("same weights, module off");
    assert!(
        max_abs_diff(&on, &logits(&off, &d, &[&s])) > 1e-4,
        "the module did nothing"
    );

    let json = serde_json::to_string(&small_config().causal).expect("json");
    assert!(!json.contains("visual_backdoor_at"), "{json}");
    let old: CausalConfig = serde_json::from_str(&json).expect("old config");
    assert_eq!(old.visual_backdoor_at, VisualBackdoorAt::Panorama);
}

#[test]
fn causal_switches_and_the_local_branch_change_the_output() {
    let cfg = small_config();
    let (vm, m) = model(&cfg);
    let d = dicts(&cfg, 3);
    let s = sample(4, 1, 3, 6);
    let base = logits(&m, &d, &[&s]);
    let variants: Vec<(&str, RsmpConfig)> = vec![
        ("text back-door off", {
            let mut c = cfg.clone();
            c.causal.text_backdoor = false;
            c
        }),
        ("visual back-door off", {
            let mut c = cfg.clone();
            c.causal.visual_backdoor = false;
            c
        }),
        ("front-door off", {
            let mut c = cfg.clone();
            c.causal.frontdoor = false;
            c
        }),
        ("all causal off", {
            let mut c = cfg.clone();
            c.causal = CausalConfig::all(false);
            c
        }),
        ("no local branch", {
            let mut c = cfg.clone();
            c.local_branch = false;
            c
        }),
    ];
    for (what, c) in variants {
        // Same weights, other switches.
        let m2 =
            Rsmp::new(&c, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
        let other = logits(&m2, &d, &[&s]);
        assert!(max_abs_diff(&base, &other) > 1e-4, "{what} changed nothing");
    }
    // The dictionaries are read: other dictionary contents, other output.
    let other = logits(&m, &dicts(&cfg, 99), &[&s]);
    assert!(max_abs_diff(&base, &other) > 1e-4);
    // Without the local branch the fused logits are the global ones.
    let mut c = cfg.clone();
    c.local_branch = false;
    let m3 = Rsmp::new(&c, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).expect("model");
    let b = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let out = m3.forward(&b, &d, false).expect("forward");
    let f = out.fused.to_vec2::<f32>().expect("v");
    let g = out.global.to_vec2::<f32>().expect("v");
    for j in [0, 2, 3, 4] {
        assert_eq!(f[0][j], g[0][j]);
    }
}

#[test]
fn save_load_round_trip_gives_identical_logits() {
    let cfg = small_config();
    let (vm, m) = model(&cfg);
    let d = dicts(&cfg, 4);
    let s = sample(5, 2, 2, 4);
    let dir = tempfile::tempdir().expect("tmp");
    let path = dir.path().join("rsmp.safetensors");
    vm.save(&path).expect("save");
    let loaded = load_module(&path, |vb| Rsmp::new(&cfg, vb)).expect("load");
    // The loaded weights are plain tensors (the inference path, fused kernels): compare with
    // the same weights as plain tensors, exactly, and with the variables to float rounding.
    let plain = clash_nn::plain_tensors(&vm).expect("plain tensors");
    let same = Rsmp::new(
        &cfg,
        VarBuilder::from_tensors(plain, DType::F32, &Device::Cpu),
    )
    .expect("model");
    assert_eq!(logits(&same, &d, &[&s]), logits(&loaded, &d, &[&s]));
    assert!(max_abs_diff(&logits(&m, &d, &[&s]), &logits(&loaded, &d, &[&s])) < 1e-4);
}

#[test]
fn missing_or_misshaped_tensors_are_rejected_by_name() {
    let cfg = small_config();
    let (vm, _m) = model(&cfg);
    let dir = tempfile::tempdir().expect("tmp");
    let full: std::collections::HashMap<String, Tensor> = vm
        .data()
        .lock()
        .expect("lock")
        .iter()
        .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
        .collect();
    let mut missing = full.clone();
    missing.remove("global_head.b.weight");
    let p1 = dir.path().join("missing.safetensors");
    candle_core::safetensors::save(&missing, &p1).expect("save");
    let e = load_module(&p1, |vb| Rsmp::new(&cfg, vb))
        .expect_err("must fail")
        .to_string();
    assert!(
        e.contains("global_head.b.weight") && e.contains("missing.safetensors"),
        "{e}"
    );

    let mut bad = full.clone();
    bad.insert(
        "view_proj.weight".into(),
        Tensor::zeros((cfg.hidden, VIEW_DIM + 1), DType::F32, &Device::Cpu).expect("t"),
    );
    let p2 = dir.path().join("bad.safetensors");
    candle_core::safetensors::save(&bad, &p2).expect("save");
    let e = load_module(&p2, |vb| Rsmp::new(&cfg, vb))
        .expect_err("must fail")
        .to_string();
    assert!(
        e.contains("view_proj.weight") && e.contains("bad.safetensors"),
        "{e}"
    );

    // A truncated file.
    let bytes = std::fs::read(dir.path().join("bad.safetensors")).expect("read");
    let p3 = dir.path().join("cut.safetensors");
    std::fs::write(&p3, &bytes[..bytes.len() / 2]).expect("write");
    let e = load_module(&p3, |vb| Rsmp::new(&cfg, vb))
        .expect_err("must fail")
        .to_string();
    assert!(e.contains("cut.safetensors"), "{e}");
}

#[test]
fn bad_sample_shapes_are_errors() {
    let mut s = sample(6, 1, 2, 3);
    s.views.pop();
    let e = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect_err("must fail");
    assert!(e.to_string().contains("view values"), "{e}");
    let mut s = sample(6, 1, 2, 3);
    s.nodes[1].feature.push(0.0);
    let e = collate(&[&s], 12, VIEW_DIM, TEXT_DIM).expect_err("must fail");
    assert!(e.to_string().contains("g0"), "{e}");
}

#[test]
fn training_learns_a_rule_that_the_node_features_reveal() {
    // Label: the ghost whose position feature [0] (sin of its heading) is largest.
    let cfg = small_config();
    let (vm, m) = model_to_train(&cfg);
    let d = dicts(&cfg, 5);
    let mut samples: Vec<DecisionSample> = (0..64).map(|k| sample(100 + k, 2, 4, 5)).collect();
    for s in &mut samples {
        let best = (0..s.nodes.len())
            .filter(|&i| s.nodes[i].ghost)
            .max_by(|&a, &b| s.nodes[a].pos[0].total_cmp(&s.nodes[b].pos[0]))
            .expect("ghost");
        s.label = Some(best as u32 + 1);
    }
    let refs: Vec<&DecisionSample> = samples.iter().collect();
    let b = collate(&refs, 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let labels: Vec<u32> = samples.iter().map(|s| s.label.expect("l")).collect();
    let labels = Tensor::from_vec(labels, 64, &Device::Cpu).expect("t");
    let loss_of = |train: bool| {
        let out = m.forward(&b, &d, train).expect("forward");
        clash_rsmp::model::cross_entropy(&out.fused, &labels).expect("ce")
    };
    let (first, last) = fit(&vm, 150, loss_of);
    assert!(first > 1.2 && last < 0.3 * first, "loss {first} → {last}");
}

/// candle-nn's fused layer-norm and softmax kernels have no backward pass; the model uses
/// differentiable versions, so every parameter must receive a gradient.
#[test]
fn every_parameter_receives_a_gradient() {
    every_parameter_of(&small_config());
    // CLASH's layout: gates, the split text back-door, and the visual back-door on the views
    // (ungated).
    let mut c = small_config();
    c.causal.gated = true;
    c.causal.split_text_backdoor = true;
    c.causal.visual_backdoor_at = VisualBackdoorAt::Views;
    every_parameter_of(&c);
}

fn every_parameter_of(cfg: &RsmpConfig) {
    let cfg = cfg.clone();
    let (vm, m) = model(&cfg);
    let mut d = dicts(&cfg, 5);
    if cfg.causal.split_text_backdoor {
        let kinds = vec![0f32, 0.0, 0.0, 1.0, 1.0, 1.0];
        d.text_backdoor_is_landmark = Some(Tensor::from_vec(kinds, 6, &Device::Cpu).expect("mask"));
    }
    // In half the samples g0 is not a candidate of this step and there is no way back, so g0's
    // local logit is 0: otherwise the local head's output bias shifts every selectable logit
    // alike and its gradient is exactly zero (softmax is shift-invariant).
    let samples: Vec<DecisionSample> = (0..8)
        .map(|k| {
            let mut s = sample(100 + k, 2, 4, 5);
            if k % 2 == 1 {
                s.cands.remove(0);
                s.cands.pop();
            }
            s
        })
        .collect();
    let refs: Vec<&DecisionSample> = samples.iter().collect();
    let b = collate(&refs, 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let labels = [0u32, 3, 4, 5, 6, 3, 0, 4];
    let mut samples = samples;
    for (s, l) in samples.iter_mut().zip(labels) {
        s.label = Some(l);
    }
    let refs: Vec<&DecisionSample> = samples.iter().collect();
    let t = clash_rsmp::sample::targets(&refs).expect("targets");
    let out = m.forward(&b, &d, false).expect("forward");
    let loss = m.losses(&out, &b, &t).expect("losses").total;
    let grads = loss.backward().expect("backward");
    let data = vm.data().lock().expect("lock");
    let norm = |v: &candle_core::Var| {
        grads
            .get(v.as_tensor())
            .and_then(|g| g.abs().ok()?.sum_all().ok()?.to_scalar::<f32>().ok())
    };
    // Biases that shift a whole softmax row alike get an exactly-zero gradient in exact
    // arithmetic (softmax is shift-invariant), so rounding alone decides whether they read 0:
    // the graph-distance bias (added to every attention logit of a row) and the global head's
    // output bias (added to every global slot). They must stay near zero; every other
    // parameter must receive a gradient.
    const SHIFT_INVARIANT: [&str; 2] = ["graph_bias.bias", "global_head.b.bias"];
    for name in SHIFT_INVARIANT {
        let n = norm(&data[name]).unwrap_or(0.0);
        assert!(n < 1e-4, "{name} should be shift-invariant, gradient {n}");
    }
    let mut without: Vec<&String> = data
        .iter()
        .filter(|(k, _)| !SHIFT_INVARIANT.contains(&k.as_str()))
        .filter(|(_, v)| norm(v).is_none_or(|n| n == 0.0))
        .map(|(k, _)| k)
        .collect();
    without.sort();
    assert!(without.is_empty(), "no gradient reaches {without:?}");
}

/// What the agent runs — the instruction memory computed once and reused over the episode's
/// steps, on plain (non-variable) weights, so through candle's fused kernels — gives the
/// logits of training's whole forward pass on variables.
#[test]
fn the_cached_inference_path_gives_the_training_paths_logits() {
    let cfg = small_config();
    let (vm, trained) = model(&cfg);
    let d = dicts(&cfg, 4);
    let plain = clash_nn::plain_tensors(&vm).expect("plain tensors");
    let inference = Rsmp::new(
        &cfg,
        VarBuilder::from_tensors(plain, DType::F32, &Device::Cpu),
    )
    .expect("model");
    let first = sample(11, 2, 3, 9);
    // A later step of the same episode: same instruction, another map.
    let mut later = sample(12, 3, 4, 9);
    later.text = first.text.clone();
    let b = collate(&[&first], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    let memory = inference
        .instruction_memory(&b.text, &b.text_mask, &d, false)
        .expect("memory");
    for s in [&first, &later] {
        let b = collate(&[s], 12, VIEW_DIM, TEXT_DIM).expect("collate");
        let cached = inference
            .step(&b, &memory, false)
            .expect("step")
            .fused
            .to_vec2::<f32>()
            .expect("vec");
        let whole = logits(&trained, &d, &[s]);
        let diff = max_abs_diff(&cached, &whole);
        assert!(diff < 1e-4, "cached inference differs by {diff}");
    }
    // A memory of another batch size is refused, not broadcast.
    let two = collate(&[&first, &later], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    assert!(inference.step(&two, &memory, false).is_err());
}

#[test]
fn matching_loss_is_the_binary_cross_entropy_of_both_sides() {
    let dev = Device::Cpu;
    let pos = Tensor::new(&[0f32, 2.0, 100.0], &dev).expect("pos");
    let neg = Tensor::new(&[-1f32, 3.0, -100.0], &dev).expect("neg");
    let got = clash_rsmp::model::matching_loss(&pos, &neg)
        .expect("loss")
        .to_scalar::<f32>()
        .expect("scalar");
    // −log σ(x) for the true pairs, −log(1 − σ(x)) for the others, each side's mean.
    let sp = |x: f64| (1.0 + x.exp()).ln();
    let want = (sp(-0.0) + sp(-2.0) + sp(-100.0)) / 3.0 + (sp(-1.0) + sp(3.0) + sp(-100.0)) / 3.0;
    assert!((got as f64 - want).abs() < 1e-5, "{got} vs {want}");
}

/// Each sample's instruction is a noisy copy of its own views: the matching head, through
/// the cross-modal layers, learns to tell it from another sample's; without the head there is
/// no logit, and the head needs both branches.
#[test]
fn the_matching_head_learns_which_instruction_belongs_to_a_sample() {
    let mut cfg = small_config();
    let (_, plain) = model(&cfg);
    let d = dicts(&cfg, 5);
    let one = sample(1, 2, 3, 5);
    let b = collate(&[&one], 12, VIEW_DIM, TEXT_DIM).expect("collate");
    assert!(plain
        .forward(&b, &d, false)
        .expect("fwd")
        .match_logit
        .is_none());
    cfg.match_head = true;
    let mut no_local = cfg.clone();
    no_local.local_branch = false;
    assert!(no_local.validate().is_err());
    let (vm, m) = model_to_train(&cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let samples: Vec<DecisionSample> = (0..32)
        .map(|k| {
            let mut s = sample(300 + k, 2, 3, 4);
            let mut text = Vec::new();
            for t in 0..4 {
                text.extend(
                    s.views[t * VIEW_DIM..t * VIEW_DIM + TEXT_DIM]
                        .iter()
                        .map(|v| v + 0.1 * rng.gen_range(-1.0f32..1.0)),
                );
            }
            s.text = Arc::new(TextStates {
                data: text,
                len: 4,
                dim: TEXT_DIM,
            });
            s
        })
        .collect();
    let swapped: Vec<DecisionSample> = (0..32)
        .map(|k| DecisionSample {
            text: samples[(k + 1) % 32].text.clone(),
            ..samples[k].clone()
        })
        .collect();
    let batch = |v: &[DecisionSample]| {
        let refs: Vec<&DecisionSample> = v.iter().collect();
        collate(&refs, 12, VIEW_DIM, TEXT_DIM).expect("collate")
    };
    let (bp, bn) = (batch(&samples), batch(&swapped));
    let loss_of = |train: bool| {
        let p = m
            .forward(&bp, &d, train)
            .expect("pos")
            .match_logit
            .expect("head");
        let n = m
            .forward(&bn, &d, train)
            .expect("neg")
            .match_logit
            .expect("head");
        clash_rsmp::model::matching_loss(&p, &n).expect("loss")
    };
    let (first, last) = fit(&vm, 150, loss_of);
    // Chance is 2·ln 2 ≈ 1.39.
    assert!(first > 1.2 && last < 0.5 * first, "loss {first} → {last}");
}

/// Two ghost candidates, one on the left (+90°, CCW positive) and one on the right, in a
/// random order; the instruction is filler tokens with one direction word ("left" or
/// "right", a fixed vector) at a random place. Views and node features are noise, so only
/// reading the word against the candidates' headings gives the teacher's ghost. On held-out
/// samples (new fillers, places, views) the trained network must pick it.
fn turn_samples(seed: u64, n: usize, words: &[Vec<f32>; 2]) -> Vec<DecisionSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            let mut s = sample(seed * 1000 + k as u64, 1, 2, 6);
            let word = rng.gen_range(0..2usize); // 0: left, 1: right
            let at = rng.gen_range(0..6usize);
            let mut text = randv(&mut rng, 6 * TEXT_DIM);
            text[at * TEXT_DIM..(at + 1) * TEXT_DIM].copy_from_slice(&words[word]);
            s.text = Arc::new(TextStates {
                data: text,
                len: 6,
                dim: TEXT_DIM,
            });
            // Candidate 0 goes to ghost slot 2, candidate 1 to slot 3; which one is left is
            // drawn.
            let left_first = rng.gen_bool(0.5);
            for (c, cand) in s.cands.iter_mut().take(2).enumerate() {
                let is_left = (c == 0) == left_first;
                let h = if is_left { FRAC_PI_2 } else { -FRAC_PI_2 };
                cand.interp = clash_rsmp::sample::heading_weights(h, 12);
                cand.pos[0] = h.sin() as f32;
                cand.pos[1] = h.cos() as f32;
                if is_left == (word == 0) {
                    s.label = Some(2 + c as u32);
                }
            }
            s
        })
        .collect()
}

#[test]
fn training_learns_to_turn_where_the_words_say() {
    let cfg = small_config();
    let (vm, m) = model_to_train(&cfg);
    let d = dicts(&cfg, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(77);
    let words = [randv(&mut rng, TEXT_DIM), randv(&mut rng, TEXT_DIM)];
    let train = turn_samples(1, 96, &words);
    let test = turn_samples(2, 64, &words);
    let batch = |v: &[DecisionSample]| {
        let refs: Vec<&DecisionSample> = v.iter().collect();
        collate(&refs, 12, VIEW_DIM, TEXT_DIM).expect("collate")
    };
    let labels = |v: &[DecisionSample]| {
        let l: Vec<u32> = v.iter().map(|s| s.label.expect("label")).collect();
        Tensor::from_vec(l, v.len(), &Device::Cpu).expect("labels")
    };
    let (bt, lt) = (batch(&train), labels(&train));
    let loss_of = |train: bool| {
        let out = m.forward(&bt, &d, train).expect("forward");
        clash_rsmp::model::cross_entropy(&out.fused, &lt).expect("ce")
    };
    let (first, last) = fit(&vm, 200, loss_of);
    let out = logits(&m, &d, &test.iter().collect::<Vec<_>>());
    let right = out
        .iter()
        .zip(&test)
        .filter(|(row, s)| {
            let best = (0..row.len()).max_by(|&a, &b| row[a].total_cmp(&row[b]));
            best == s.label.map(|l| l as usize)
        })
        .count();
    assert!(
        right as f64 >= 0.9 * test.len() as f64,
        "held out: {right} of {} (train loss {first} → {last})",
        test.len()
    );
}
