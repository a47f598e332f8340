//! Pen (adroit-tasks §3): rotate the pen in hand to the target orientation.

use super::{dist, norm, sub, uniform, ObsWriter, Outcome, Task, TaskId};
use crate::rotation::euler2quat;
use rand::RngCore;
use soil_mujoco::{MjError, Model, ObjKind, Sim};
use soil_protocol::{EnvState, StateError};

pub struct Pen {
    object: usize,   // body Object (the pen)
    target: usize,   // body target (its orientation is randomized)
    eps_ball: usize, // site marking the desired position
    top: usize,      // sites object_top / object_bottom
    bottom: usize,
    target_top: usize, // sites target_top / target_bottom
    target_bottom: usize,
    /// Lengths measured once after loading, as v0 does (both 0.13).
    pen_length: f64,
    target_length: f64,
}

impl Pen {
    pub fn bind(m: &Model) -> Result<Self, MjError> {
        Ok(Pen {
            object: m.id(ObjKind::Body, "Object")?,
            target: m.id(ObjKind::Body, "target")?,
            eps_ball: m.id(ObjKind::Site, "eps_ball")?,
            top: m.id(ObjKind::Site, "object_top")?,
            bottom: m.id(ObjKind::Site, "object_bottom")?,
            target_top: m.id(ObjKind::Site, "target_top")?,
            target_bottom: m.id(ObjKind::Site, "target_bottom")?,
            pen_length: 1.0,
            target_length: 1.0,
        })
    }

    /// Unit axes u (pen) and v (target).
    fn axes(&self, sim: &Sim) -> ([f64; 3], [f64; 3]) {
        let scale = |v: [f64; 3], l: f64| [v[0] / l, v[1] / l, v[2] / l];
        let u = sub(
            sim.site_pos_world(self.top),
            sim.site_pos_world(self.bottom),
        );
        let v = sub(
            sim.site_pos_world(self.target_top),
            sim.site_pos_world(self.target_bottom),
        );
        (scale(u, self.pen_length), scale(v, self.target_length))
    }
}

fn dot(a: [f64; 3], b: [f64; 3]) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Task for Pen {
    fn id(&self) -> TaskId {
        TaskId::Pen
    }

    fn obs_dim(&self) -> usize {
        45
    }

    fn init(&mut self, sim: &mut Sim) {
        self.pen_length = norm(sub(
            sim.site_pos_world(self.top),
            sim.site_pos_world(self.bottom),
        ));
        self.target_length = norm(sub(
            sim.site_pos_world(self.target_top),
            sim.site_pos_world(self.target_bottom),
        ));
    }

    fn randomize(&self, m: &mut Model, rng: &mut dyn RngCore) {
        let a = uniform(rng, -1.0, 1.0);
        let b = uniform(rng, -1.0, 1.0);
        m.body_quat_mut()[4 * self.target..4 * self.target + 4]
            .copy_from_slice(&euler2quat([a, b, 0.0]));
    }

    fn observe(&self, sim: &Sim, out: &mut [f64]) {
        let o = sim.body_xpos(self.object);
        let e = sim.site_pos_world(self.eps_ball);
        let (u, v) = self.axes(sim);
        ObsWriter::new(out)
            .put(&sim.qpos()[..24])
            .put(&o)
            .put(&sim.qvel()[24..30])
            .put(&u)
            .put(&v)
            .put(&sub(o, e))
            .put(&sub(u, v))
            .done();
    }

    fn evaluate(&self, sim: &Sim) -> Outcome {
        let o = sim.body_xpos(self.object);
        let d = dist(o, sim.site_pos_world(self.eps_ball));
        let (u, v) = self.axes(sim);
        let c = dot(u, v);
        let mut r = -d + c;
        if d < 0.075 && c > 0.9 {
            r += 10.0;
        }
        if d < 0.075 && c > 0.95 {
            r += 50.0;
        }
        let dropped = o[2] < 0.075;
        if dropped {
            r -= 5.0;
        }
        Outcome {
            reward: r,
            goal_achieved: d < 0.075 && c > 0.95,
            done: dropped,
        }
    }

    fn get_state(&self, sim: &Sim) -> EnvState {
        let mut s = EnvState::default();
        s.insert("qpos", sim.qpos());
        s.insert("qvel", sim.qvel());
        s.insert(
            "desired_orien",
            &sim.model().body_quat()[4 * self.target..4 * self.target + 4],
        );
        s
    }

    /// Writes the target quaternion raw, without normalizing, as the references do.
    fn set_model_state(&self, m: &mut Model, s: &EnvState) -> Result<(), StateError> {
        let q = s.get("desired_orien", 4)?;
        m.body_quat_mut()[4 * self.target..4 * self.target + 4].copy_from_slice(q);
        Ok(())
    }
}
