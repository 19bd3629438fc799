//! The checkpoint round trip and the refusals of bad checkpoints.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clash_control::Controller;
use clash_core::{ActionConfig, Environment, SensorConfig};
use clash_ddppo::checkpoint::{save, CheckpointConfig, FORMAT_VERSION, MODEL_FILE};
use clash_ddppo::controller::ActionChoice;
use clash_ddppo::model::{DdppoConfig, DdppoNet, PolicyInput};
use clash_ddppo::{DdppoController, DdppoPolicy};
use clash_world::house::{generate_house, HouseConfig};
use clash_world::{SceneLibrary, WorldEnv};
use rand::SeedableRng;
use std::path::Path;
use std::sync::Arc;

fn fresh(dir: &Path) -> (VarMap, DdppoNet) {
    let mut vm = VarMap::new();
    let net = DdppoNet::new(
        DdppoConfig::tiny(),
        VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu),
    )
    .expect("net");
    net.initialise(&mut vm, 5).expect("init");
    save(dir, &DdppoConfig::tiny(), &vm, &"made by a test").expect("save");
    // The same weights as plain tensors, as a loaded checkpoint holds them: with variables,
    // clash-nn's layers take their differentiable paths, equal only to float rounding.
    drop(net);
    let plain = clash_nn::plain_tensors(&vm).expect("plain tensors");
    let net = DdppoNet::new(
        DdppoConfig::tiny(),
        VarBuilder::from_tensors(plain, DType::F32, &Device::Cpu),
    )
    .expect("net");
    (vm, net)
}

fn input(seed: f32) -> PolicyInput {
    let px = DdppoConfig::tiny().depth_px;
    let depth: Vec<f32> = (0..px * px)
        .map(|i| ((i as f32 * 0.37 + seed).sin() + 1.0) / 2.0)
        .collect();
    PolicyInput::from_host(depth, vec![1.5, 0.6, 0.8], &[1], px, &Device::Cpu).expect("input")
}

#[test]
fn a_saved_policy_loads_with_identical_outputs_and_actions() {
    let tmp = tempfile::tempdir().expect("tmp");
    let dir = tmp.path().join("ddppo");
    let (_vm, net) = fresh(&dir);
    let loaded = DdppoPolicy::load(&dir).expect("load");
    let dev = Device::Cpu;
    let h = net.zero_hidden(1, &dev).expect("h");
    let mask = Tensor::ones((1, 1), DType::F32, &dev).expect("mask");
    let a = net.forward(&input(0.3), &h, &mask).expect("forward");
    let b = loaded.net.forward(&input(0.3), &h, &mask).expect("forward");
    let la = a
        .logits
        .flatten_all()
        .expect("ok")
        .to_vec1::<f32>()
        .expect("ok");
    let lb = b
        .logits
        .flatten_all()
        .expect("ok")
        .to_vec1::<f32>()
        .expect("ok");
    assert_eq!(la, lb);
    // The STOP bias of a fresh network survives the round trip.
    assert!(la[0] < la[1] - 1.0, "{la:?}");

    // The same walk in a house, action for action.
    let scene = generate_house("t", 4, &HouseConfig::default());
    let lib = Arc::new(SceneLibrary::from_scenes(vec![scene], Default::default()));
    let world = lib.get("t").expect("ok");
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
    let g = clash_world::pointgoal::sample_point_goal(&world, "t", &Default::default(), &mut rng)
        .expect("goal");
    let in_memory = Arc::new(DdppoPolicy {
        config: CheckpointConfig {
            format_version: FORMAT_VERSION,
            model: DdppoConfig::tiny(),
        },
        net,
        dir: dir.clone(),
    });
    let walk = |policy: Arc<DdppoPolicy>| {
        let mut env = WorldEnv::new(
            lib.clone(),
            SensorConfig {
                rgb: false,
                ..Default::default()
            },
            ActionConfig::default(),
        );
        env.place("t", g.start).expect("ok");
        let mut c = DdppoController::new(policy).with_choice(ActionChoice::Sample);
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let o = c.go_to(&mut env, g.goal, &mut rng).expect("ok");
        (o.steps, o.collisions, env.pose())
    };
    let (s1, c1, p1) = walk(in_memory);
    let (s2, c2, p2) = walk(Arc::new(loaded));
    assert!(s1 > 0);
    assert_eq!((s1, c1), (s2, c2));
    assert_eq!(p1, p2);
}

fn load_err(dir: &Path) -> String {
    DdppoPolicy::load(dir)
        .expect_err("must be refused")
        .to_string()
}

#[test]
fn bad_checkpoints_are_refused_naming_the_file_and_the_fault() {
    let tmp = tempfile::tempdir().expect("tmp");
    // Missing folder.
    let e = load_err(&tmp.path().join("nowhere"));
    assert!(e.contains("nowhere") && e.contains("not found"), "{e}");

    // Truncated weights.
    let dir = tmp.path().join("truncated");
    fresh(&dir);
    let w = dir.join(MODEL_FILE);
    let bytes = std::fs::read(&w).expect("ok");
    std::fs::write(&w, &bytes[..bytes.len() / 2]).expect("ok");
    let e = load_err(&dir);
    assert!(e.contains(MODEL_FILE) && e.contains("unreadable"), "{e}");

    // A NaN weight.
    let dir = tmp.path().join("nan");
    let (vm, _) = fresh(&dir);
    let data = vm.data().lock().expect("ok");
    let v = data.get("critic.weight").expect("critic.weight");
    let mut vals = v
        .as_tensor()
        .flatten_all()
        .expect("ok")
        .to_vec1::<f32>()
        .expect("ok");
    vals[3] = f32::NAN;
    v.set(&Tensor::from_vec(vals, v.as_tensor().shape(), &Device::Cpu).expect("ok"))
        .expect("ok");
    drop(data);
    vm.save(dir.join(MODEL_FILE)).expect("ok");
    let e = load_err(&dir);
    assert!(e.contains("critic.weight") && e.contains("NaN"), "{e}");

    // A config of another format, and one that cannot run.
    let dir = tmp.path().join("format");
    fresh(&dir);
    let c = dir.join("config.json");
    let text = std::fs::read_to_string(&c).expect("ok");
    std::fs::write(
        &c,
        text.replace("\"format_version\": 1", "\"format_version\": 7"),
    )
    .expect("ok");
    let e = load_err(&dir);
    assert!(e.contains("format_version 7"), "{e}");
    std::fs::write(&c, text.replace("\"depth_px\": 32", "\"depth_px\": 30")).expect("ok");
    let e = load_err(&dir);
    assert!(e.contains("depth_px 30"), "{e}");

    // Weights of another shape than the config says.
    std::fs::write(&c, text.replace("\"hidden\": 128", "\"hidden\": 64")).expect("ok");
    let e = load_err(&dir);
    assert!(e.contains(MODEL_FILE), "{e}");
}
