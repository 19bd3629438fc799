//! Times one PPO minibatch of the policy (64 steps × 8 environments = 512 depth images):
//! the encoder alone and the whole network with the GRU unrolled, forward and backward.
//! `cargo run --release -p clash-ddppo --example timing`
use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use clash_ddppo::model::{DdppoConfig, DdppoNet, PolicyInput};
fn main() -> candle_core::Result<()> {
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let net = DdppoNet::new(
        DdppoConfig::tiny(),
        VarBuilder::from_varmap(&vm, DType::F32, &dev),
    )?;
    let (t, b) = (64usize, 8usize);
    let n = t * b;
    let input =
        PolicyInput::from_host(vec![0.5; n * 1024], vec![1.0; n * 3], &vec![1; n], 32, &dev)?;
    let masks = Tensor::ones((t, b), DType::F32, &dev)?;
    let h0 = net.zero_hidden(b, &dev)?;
    for _ in 0..3 {
        let s = std::time::Instant::now();
        let e = net.encode(&input)?;
        let l = e.sum_all()?;
        let t1 = s.elapsed();
        let _g = l.backward()?;
        let t2 = s.elapsed();
        let o = net.forward_sequence(&input, &h0, &masks)?;
        let l = (o.logits.sum_all()? + o.values.sum_all()?)?;
        let t3 = s.elapsed();
        let _g = l.backward()?;
        let t4 = s.elapsed();
        println!(
            "encode fwd {:?} bwd {:?} | full fwd {:?} bwd {:?}",
            t1,
            t2 - t1,
            t3 - t2,
            t4 - t3
        );
    }
    Ok(())
}
