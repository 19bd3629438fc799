//! ETPNav's Tryout controller ([`vlnce_baselines/common/environments.py`](https://github.com/MarSaKi/ETPNav/blob/db93a9fee876b65df88c8fc75290949eb8d12e69/vlnce_baselines/common/environments.py), used there with
//! sliding off): face the target and take ⌊d / step⌋ forward steps, stopping at the first
//! collision. If steps remain, turn a random 90° or 270° and try the (head, tail) turn pairs
//! (0, 270), (330, 300), (330, 330), (300, 30), (330, 60), (330, 90): relative directions
//! 90, 60, 30, −30, −60, −90 from the 90° start, mirrored from the 270° start. A direction is
//! free when one forward step changes the position; then the tail turn brings the agent back
//! to the target heading and it takes the remaining steps.

use crate::{face, forward, horizontal_distance, turn_deg, ControlOutcome, Controller};
use clash_core::{CoreError, Environment, Vec3};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// (head, tail) turns in degrees counter-clockwise, from the 90° start.
pub const TRY_PAIRS: [(f64, f64); 6] = [
    (0.0, 270.0),
    (330.0, 300.0),
    (330.0, 330.0),
    (300.0, 30.0),
    (330.0, 60.0),
    (330.0, 90.0),
];

#[derive(Debug, Clone, Copy, Default)]
pub struct Tryout;

impl Controller for Tryout {
    fn name(&self) -> &str {
        "tryout"
    }
    fn go_to(
        &mut self,
        env: &mut dyn Environment,
        target: Vec3,
        rng: &mut ChaCha8Rng,
    ) -> Result<ControlOutcome, CoreError> {
        let mut out = ControlOutcome::default();
        let step = env.action_config().forward_step_m;
        if !face(env, target, &mut out)? {
            return Ok(out);
        }
        let mut remaining =
            (horizontal_distance(env.pose().position, target) / step).floor() as usize;
        let mut blocked = false;
        while remaining > 0 {
            let (alive, moved) = forward(env, &mut out)?;
            if !alive {
                return Ok(out);
            }
            remaining -= 1;
            // Blocked: the step did not change the position (sliding off) or collided.
            if !moved || out.collisions > 0 {
                blocked = true;
                break;
            }
        }
        if blocked && remaining > 0 {
            let start = if rng.gen_bool(0.5) { 90.0 } else { 270.0 };
            let mirror = |d: f64| {
                if start == 270.0 {
                    (360.0 - d).rem_euclid(360.0)
                } else {
                    d
                }
            };
            if !turn_deg(env, start, &mut out)? {
                return Ok(out);
            }
            for (head, tail) in TRY_PAIRS {
                if !turn_deg(env, mirror(head), &mut out)? {
                    return Ok(out);
                }
                let (alive, moved) = forward(env, &mut out)?;
                if !alive {
                    return Ok(out);
                }
                if moved {
                    if !turn_deg(env, mirror(tail), &mut out)? {
                        return Ok(out);
                    }
                    remaining = remaining.saturating_sub(1);
                    for _ in 0..remaining {
                        let (alive, moved) = forward(env, &mut out)?;
                        if !alive {
                            return Ok(out);
                        }
                        if !moved {
                            break;
                        }
                    }
                    break;
                }
            }
        }
        out.reached = horizontal_distance(env.pose().position, target) < step;
        Ok(out)
    }
}
