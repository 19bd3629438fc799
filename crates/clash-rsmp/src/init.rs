//! Initial weights of a planner trained from scratch.
//!
//! The network's layers are built with candle's defaults (Kaiming-normal linear weights, std
//! √(2/fan_in): 0.125 at hidden 128; uniform biases; standard-normal embeddings). DUET and
//! CLASH build theirs from `BertPreTrainedModel` and so start from BERT's `_init_weights`:
//! every linear weight and embedding drawn from N(0, 0.02²), biases 0, layer norms 1 and 0
//! ([`WeightInit::Bert`], [`vlnce_baselines/models/etp/vilmodel*.py`](https://github.com/CrystalSixone/VLN_CLASH/blob/53f40f6065f629c95edc8548948018ab7bbe4062/vlnce_baselines/models/etp/vilmodel_scalevln.py) → `init_weights`).
//! Initialisation matters only to training: a checkpoint loads its own weights either way.
//! [`initialise`] is seeded, so a network built and initialised twice is the same network
//! (candle draws its layer defaults from an unseeded generator); `clash-train` starts every
//! planner from it, and the model's own training tests use it to be reproducible.
//!
//! It matters a great deal there. With candle's defaults the causal modules' residual branches
//! (two linear maps in a row in the back-door, attention outputs in the front-door) start
//! several times larger than the states they adjust, and the planner learned to read almost
//! nothing of the instruction; the same recipe from BERT's initialisation reads it (val_unseen
//! SR 50.0 with its own instructions against 25.0 with another route's; docs/rsmp.md,
//! "Initialisation"). The shipped checkpoint starts from it.

use candle_core::{DType, Tensor};
use candle_nn::VarMap;
use rand::Rng;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// How the planner's weights start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[serde(rename_all = "kebab-case")]
pub enum WeightInit {
    /// candle's layer defaults (the checkpoints trained before this choice existed).
    Kaiming,
    /// BERT's, as DUET and CLASH: linear weights and embeddings N(0, 0.02²), biases 0.
    Bert,
}

impl WeightInit {
    /// The command line's spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::Kaiming => "kaiming",
            Self::Bert => "bert",
        }
    }
}

/// BERT's `initializer_range`.
pub const BERT_STD: f64 = 0.02;

/// Overwrite the variables of a freshly built network with `init`'s values (seeded): a
/// two-dimensional tensor (a linear weight or an embedding table) and a one-dimensional one
/// that is neither a layer norm's weight nor a bias (a learned token such as `local_cls`)
/// from N(0, 0.02²); every bias 0. Layer-norm weights keep 1. [`WeightInit::Kaiming`] leaves the
/// variables as built. Returns how many variables were drawn and how many zeroed.
pub fn initialise(
    varmap: &VarMap,
    init: WeightInit,
    seed: u64,
) -> candle_core::Result<(usize, usize)> {
    if init == WeightInit::Kaiming {
        return Ok((0, 0));
    }
    let data = varmap
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("the planner's variables are poisoned".into()))?;
    // Sorted, so the draws depend on the seed alone (a HashMap's order does not).
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (mut drawn, mut zeroed) = (0, 0);
    for name in names {
        let var = &data[name];
        let t = var.as_tensor();
        let leaf = name.rsplit('.').next().unwrap_or(name);
        // A layer norm's parameters are the only one-dimensional "weight"s (linear weights and
        // embedding tables are two-dimensional), and every bias, a layer norm's included,
        // starts at 0.
        let value = match (t.rank(), leaf) {
            (_, "bias") => {
                zeroed += 1;
                t.zeros_like()?
            }
            (1, "weight") => continue,
            (1 | 2, _) => {
                drawn += 1;
                let v: Vec<f32> = (0..t.elem_count())
                    .map(|_| (BERT_STD * standard_normal(&mut rng)) as f32)
                    .collect();
                Tensor::from_vec(v, t.shape(), t.device())?.to_dtype(DType::F32)?
            }
            _ => continue,
        };
        var.set(&value)?;
    }
    Ok((drawn, zeroed))
}

/// One draw of N(0, 1) (Box–Muller).
fn standard_normal(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = 1.0 - rng.gen::<f64>();
    let v: f64 = rng.gen();
    (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Rsmp, RsmpConfig};
    use candle_core::{Device, Result};
    use candle_nn::VarBuilder;

    fn fresh() -> Result<VarMap> {
        let varmap = VarMap::new();
        Rsmp::new(
            &RsmpConfig::tiny(80, 384),
            VarBuilder::from_varmap(&varmap, DType::F32, &Device::Cpu),
        )?;
        Ok(varmap)
    }

    /// Rank and values of one variable.
    fn var(varmap: &VarMap, name: &str) -> Result<(usize, Vec<f32>)> {
        let data = varmap.data().lock().expect("variables");
        let t = data[name].as_tensor();
        Ok((t.rank(), t.flatten_all()?.to_vec1()?))
    }

    fn values(varmap: &VarMap, name: &str) -> Result<Vec<f32>> {
        Ok(var(varmap, name)?.1)
    }

    fn std(v: &[f32]) -> f64 {
        let m = v.iter().map(|x| *x as f64).sum::<f64>() / v.len() as f64;
        (v.iter().map(|x| (*x as f64 - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
    }

    #[test]
    fn bert_weights_have_its_spread_zero_biases_and_unit_norms() -> Result<()> {
        let vm = fresh()?;
        // Before: candle's Kaiming weights (std √(2/128) = 0.125 for a 128 → 128 layer).
        let before = std(&values(&vm, "local_layers.0.cross.q.weight")?);
        assert!((before - 0.125).abs() < 0.01, "Kaiming std {before}");
        let (drawn, zeroed) = initialise(&vm, WeightInit::Bert, 7)?;
        let names: Vec<String> = vm
            .data()
            .lock()
            .expect("variables")
            .keys()
            .cloned()
            .collect();
        let biases = names.iter().filter(|n| n.ends_with(".bias")).count();
        assert_eq!(zeroed, biases);
        // The rest are the layer norms' weights, which stay 1.
        let mut norms = 0;
        for n in &names {
            let (rank, v) = var(&vm, n)?;
            if rank == 1 && n.ends_with(".weight") {
                norms += 1;
                assert!(v.iter().all(|x| *x == 1.0), "{n}");
            }
        }
        assert!(norms > 10, "{norms} layer norms");
        assert_eq!(drawn + zeroed + norms, names.len());
        for name in [
            "local_layers.0.cross.q.weight",
            "text_proj.weight",
            "nav_type.weight",
        ] {
            let s = std(&values(&vm, name)?);
            assert!((s - BERT_STD).abs() < 0.002, "{name}: std {s}");
        }
        assert!(values(&vm, "text_proj.bias")?.iter().all(|x| *x == 0.0));
        assert!(values(&vm, "text_ln.bias")?.iter().all(|x| *x == 0.0));
        // Seeded: the same seed gives the same weights, another seed others.
        let again = fresh()?;
        initialise(&again, WeightInit::Bert, 7)?;
        assert_eq!(values(&vm, "fuse.weight")?, values(&again, "fuse.weight")?);
        let other = fresh()?;
        initialise(&other, WeightInit::Bert, 8)?;
        assert_ne!(values(&vm, "fuse.weight")?, values(&other, "fuse.weight")?);
        // Kaiming leaves the network as built.
        let kept = fresh()?;
        let w = values(&kept, "fuse.weight")?;
        assert_eq!(initialise(&kept, WeightInit::Kaiming, 7)?, (0, 0));
        assert_eq!(values(&kept, "fuse.weight")?, w);
        Ok(())
    }
}
