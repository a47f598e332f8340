//! `soil bench sim`: env steps/s of each task against MuJoCo's own `mj_step` rate on the same
//! model, measured in one run (5 substeps per env step, same random actions, same resets).

use anyhow::Result;
use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use soil_actor::env::FRAME_SKIP;
use soil_actor::{EnvSpec, EnvVariant, TaskId};
use soil_mujoco::{ffi, Sim};
use std::path::Path;
use std::time::Instant;

#[derive(Debug, serde::Serialize)]
pub struct SimBench {
    pub task: String,
    pub steps: usize,
    /// Env steps per second of bare `mj_step` × 5 with ctrl written directly.
    pub raw_steps_per_s: f64,
    /// Env steps per second of `Env::step` (clip, map, 5 × mj_step, observation, reward).
    pub env_steps_per_s: f64,
    pub ratio: f64,
}

pub fn sim(
    tasks: &[TaskId],
    steps: usize,
    rounds: usize,
    assets: &Path,
    variant: &EnvVariant,
) -> Result<Vec<SimBench>> {
    let mut out = Vec::new();
    for &task in tasks {
        let spec = EnvSpec::new(task, assets).with_variant(variant.clone());
        let mut env = spec.build()?;
        // The same model (variant included) as the env's, stepped bare.
        let mut sim = Sim::new(variant.load(task, assets)?);
        let nu = env.act_dim();
        let mut rng = Pcg64::seed_from_u64(0);
        let actions: Vec<f64> = (0..steps * nu)
            .map(|_| rng.random_range(-1.0..1.0))
            .collect();
        let range = sim.model().actuator_ctrlrange().to_vec();
        let ctrls: Vec<f64> = actions
            .chunks(nu)
            .flat_map(|a| {
                a.iter()
                    .enumerate()
                    .map(|(i, x)| {
                        0.5 * (range[2 * i] + range[2 * i + 1])
                            + x * 0.5 * (range[2 * i + 1] - range[2 * i])
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        let horizon = task.horizon();
        // Interleave the two loops so that frequency drift and the other core's load hit both.
        let (mut raw_best, mut env_best) = (f64::INFINITY, f64::INFINITY);
        for _ in 0..rounds {
            let t0 = Instant::now();
            let (m, d) = sim.raw_parts();
            for (s, ctrl) in ctrls.chunks(nu).enumerate() {
                if s % horizon == 0 {
                    unsafe {
                        ffi::mj_resetData(m, d);
                        ffi::mj_forward(m, d);
                    }
                }
                unsafe {
                    std::ptr::copy_nonoverlapping(ctrl.as_ptr(), (*d).ctrl, nu);
                    for _ in 0..FRAME_SKIP {
                        ffi::mj_step(m, d);
                    }
                }
            }
            raw_best = raw_best.min(t0.elapsed().as_secs_f64());

            let mut reset_rng = Pcg64::seed_from_u64(1);
            let t0 = Instant::now();
            for (s, a) in actions.chunks(nu).enumerate() {
                if s % horizon == 0 {
                    env.reset(&mut reset_rng);
                }
                std::hint::black_box(env.step(a)?);
            }
            env_best = env_best.min(t0.elapsed().as_secs_f64());
        }
        let raw = steps as f64 / raw_best;
        let envr = steps as f64 / env_best;
        out.push(SimBench {
            task: task.to_string(),
            steps,
            raw_steps_per_s: raw,
            env_steps_per_s: envr,
            ratio: envr / raw,
        });
    }
    Ok(out)
}
