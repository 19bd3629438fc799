//! ETPNav's controller with sliding on: face the target, then ⌊d / step⌋ forward steps; the
//! simulator's sliding takes care of grazing contacts.

use crate::{face, forward, horizontal_distance, ControlOutcome, Controller};
use clash_core::{CoreError, Environment, Vec3};
use rand_chacha::ChaCha8Rng;

#[derive(Debug, Clone, Copy, Default)]
pub struct SlideStraight;

impl Controller for SlideStraight {
    fn name(&self) -> &str {
        "slide"
    }
    fn go_to(
        &mut self,
        env: &mut dyn Environment,
        target: Vec3,
        _rng: &mut ChaCha8Rng,
    ) -> Result<ControlOutcome, CoreError> {
        let mut out = ControlOutcome::default();
        let step = env.action_config().forward_step_m;
        if !face(env, target, &mut out)? {
            return Ok(out);
        }
        let n = (horizontal_distance(env.pose().position, target) / step).floor() as usize;
        for _ in 0..n {
            let (alive, _) = forward(env, &mut out)?;
            if !alive {
                return Ok(out);
            }
        }
        out.reached = horizontal_distance(env.pose().position, target) < step;
        Ok(out)
    }
}
