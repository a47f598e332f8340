//! Relocate (adroit-tasks §2): move the ball to a floating target.

use super::{dist, sub, uniform, ObsWriter, Outcome, Task, TaskId};
use rand::RngCore;
use soil_mujoco::{MjError, Model, ObjKind, Sim};
use soil_protocol::{EnvState, StateError};

pub struct Relocate {
    grasp: usize,  // site S_grasp
    object: usize, // body Object
    target: usize, // site target
}

impl Relocate {
    pub fn bind(m: &Model) -> Result<Self, MjError> {
        Ok(Relocate {
            grasp: m.id(ObjKind::Site, "S_grasp")?,
            object: m.id(ObjKind::Body, "Object")?,
            target: m.id(ObjKind::Site, "target")?,
        })
    }

    /// (P, O, T): palm, ball, target.
    fn points(&self, sim: &Sim) -> ([f64; 3], [f64; 3], [f64; 3]) {
        (
            sim.site_pos_world(self.grasp),
            sim.body_xpos(self.object),
            sim.site_pos_world(self.target),
        )
    }
}

impl Task for Relocate {
    fn id(&self) -> TaskId {
        TaskId::Relocate
    }

    fn obs_dim(&self) -> usize {
        39
    }

    fn randomize(&self, m: &mut Model, rng: &mut dyn RngCore) {
        let o = 3 * self.object;
        m.body_pos_mut()[o] = uniform(rng, -0.15, 0.15);
        m.body_pos_mut()[o + 1] = uniform(rng, -0.15, 0.30);
        let t = 3 * self.target;
        m.site_pos_mut()[t] = uniform(rng, -0.2, 0.2);
        m.site_pos_mut()[t + 1] = uniform(rng, -0.2, 0.2);
        m.site_pos_mut()[t + 2] = uniform(rng, 0.15, 0.35);
    }

    fn observe(&self, sim: &Sim, out: &mut [f64]) {
        let (p, o, t) = self.points(sim);
        ObsWriter::new(out)
            .put(&sim.qpos()[..30])
            .put(&sub(p, o))
            .put(&sub(p, t))
            .put(&sub(o, t))
            .done();
    }

    fn evaluate(&self, sim: &Sim) -> Outcome {
        let (p, o, t) = self.points(sim);
        let d = dist(o, t);
        let mut r = -0.1 * dist(p, o);
        if o[2] > 0.04 {
            r += 1.0 - 0.5 * dist(p, t) - 0.5 * d;
        }
        if d < 0.1 {
            r += 10.0;
        }
        if d < 0.05 {
            r += 20.0;
        }
        Outcome {
            reward: r,
            goal_achieved: d < 0.1,
            done: false,
        }
    }

    fn get_state(&self, sim: &Sim) -> EnvState {
        let (p, o, t) = self.points(sim);
        let mut s = EnvState::default();
        s.insert("hand_qpos", &sim.qpos()[..30]);
        s.insert("obj_pos", o);
        s.insert("target_pos", t);
        s.insert("palm_pos", p);
        s.insert("qpos", sim.qpos());
        s.insert("qvel", sim.qvel());
        s
    }

    /// v0 writes the ball's world position into `body_pos`, so a state with a displaced ball
    /// joint restores the displacement twice (§2 caveat 1). Kept for v0 fidelity.
    fn set_model_state(&self, m: &mut Model, s: &EnvState) -> Result<(), StateError> {
        let (o, t) = (s.get3("obj_pos")?, s.get3("target_pos")?);
        m.body_pos_mut()[3 * self.object..3 * self.object + 3].copy_from_slice(&o);
        m.site_pos_mut()[3 * self.target..3 * self.target + 3].copy_from_slice(&t);
        Ok(())
    }
}
