//! `soil bench render`: frames per second of MuJoCo's renderer on OSMesa at a resolution,
//! beside the simulation's own steps per second on the same model, measured in one run.

use anyhow::Result;
use soil_actor::{EnvSpec, TaskId};
use soil_mujoco::render::Renderer;
use std::path::Path;
use std::time::Instant;

#[derive(Debug, serde::Serialize)]
pub struct RenderBench {
    pub task: String,
    pub width: u32,
    pub height: u32,
    pub frames: usize,
    /// `mjv_updateScene` + `mjr_render` + `mjr_readPixels` (+ the row flip), per second.
    pub frames_per_s: f64,
    /// Environment steps per second with zero actions, no rendering (the same env).
    pub env_steps_per_s: f64,
    /// Making the context (uploading meshes and textures), once per renderer.
    pub setup_s: f64,
}

pub fn render(
    task: TaskId,
    width: u32,
    height: u32,
    frames: usize,
    assets: &Path,
) -> Result<RenderBench> {
    let mut env = EnvSpec::new(task, assets).build()?;
    let t0 = Instant::now();
    let mut r = Renderer::new(env.sim().model(), width, height)?;
    let setup_s = t0.elapsed().as_secs_f64();
    let camera = crate::render::free_camera(task);
    let zero = vec![0.0; env.act_dim()];
    r.render(env.sim_mut(), &camera)?; // warm-up: first-use shader and texture work
    let t0 = Instant::now();
    for _ in 0..frames {
        env.step(&zero)?;
        std::hint::black_box(r.render(env.sim_mut(), &camera)?);
    }
    let with_render = t0.elapsed().as_secs_f64();
    let t0 = Instant::now();
    for _ in 0..frames {
        env.step(&zero)?;
    }
    let sim_only = t0.elapsed().as_secs_f64();
    Ok(RenderBench {
        task: task.name().into(),
        width,
        height,
        frames,
        frames_per_s: frames as f64 / (with_render - sim_only).max(1e-9),
        env_steps_per_s: frames as f64 / sim_only.max(1e-9),
        setup_s,
    })
}
