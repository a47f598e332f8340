//! Door (adroit-tasks §4): undo the latch and swing the door open.

use super::{dist, sub, uniform, ObsWriter, Outcome, Task, TaskId};
use rand::RngCore;
use soil_mujoco::{MjError, Model, ObjKind, Sim};
use soil_protocol::{EnvState, StateError};

pub struct Door {
    grasp: usize,  // site S_grasp
    handle: usize, // site S_handle
    frame: usize,  // body frame (randomized)
    hinge: usize,  // dof of door_hinge (v0 indexes qpos by jnt_dofadr; same index here)
    latch: usize,  // qpos address of latch
}

impl Door {
    pub fn bind(m: &Model) -> Result<Self, MjError> {
        let hinge = m.id(ObjKind::Joint, "door_hinge")?;
        let latch = m.id(ObjKind::Joint, "latch")?;
        Ok(Door {
            grasp: m.id(ObjKind::Site, "S_grasp")?,
            handle: m.id(ObjKind::Site, "S_handle")?,
            frame: m.id(ObjKind::Body, "frame")?,
            hinge: m.jnt_dofadr()[hinge] as usize,
            latch: m.jnt_qposadr()[latch] as usize,
        })
    }
}

impl Task for Door {
    fn id(&self) -> TaskId {
        TaskId::Door
    }

    fn obs_dim(&self) -> usize {
        39
    }

    fn randomize(&self, m: &mut Model, rng: &mut dyn RngCore) {
        let f = 3 * self.frame;
        m.body_pos_mut()[f] = uniform(rng, -0.3, -0.2);
        m.body_pos_mut()[f + 1] = uniform(rng, 0.25, 0.35);
        m.body_pos_mut()[f + 2] = uniform(rng, 0.252, 0.35);
    }

    fn observe(&self, sim: &Sim, out: &mut [f64]) {
        let q = sim.qpos();
        let h = q[self.hinge];
        let p = sim.site_pos_world(self.grasp);
        let handle = sim.site_pos_world(self.handle);
        ObsWriter::new(out)
            .put(&q[1..28]) // ARTz = qpos[0] is not observed
            .put(&[q[self.latch], h])
            .put(&p)
            .put(&handle)
            .put(&sub(p, handle))
            .put(&[if h > 1.0 { 1.0 } else { -1.0 }])
            .done();
    }

    fn evaluate(&self, sim: &Sim) -> Outcome {
        let h = sim.qpos()[self.hinge];
        let reach = dist(
            sim.site_pos_world(self.grasp),
            sim.site_pos_world(self.handle),
        );
        let qvel_sq: f64 = sim.qvel().iter().map(|v| v * v).sum();
        let mut r = -0.1 * reach - 0.1 * (h - 1.57) * (h - 1.57) - 1e-5 * qvel_sq;
        if h > 0.2 {
            r += 2.0;
        }
        if h > 1.0 {
            r += 8.0;
        }
        if h > 1.35 {
            r += 10.0;
        }
        Outcome {
            reward: r,
            goal_achieved: h >= 1.35,
            done: false,
        }
    }

    fn get_state(&self, sim: &Sim) -> EnvState {
        let mut s = EnvState::default();
        s.insert("qpos", sim.qpos());
        s.insert("qvel", sim.qvel());
        s.insert(
            "door_body_pos",
            &sim.model().body_pos()[3 * self.frame..3 * self.frame + 3],
        );
        s
    }

    fn set_model_state(&self, m: &mut Model, s: &EnvState) -> Result<(), StateError> {
        let p = s.get3("door_body_pos")?;
        m.body_pos_mut()[3 * self.frame..3 * self.frame + 3].copy_from_slice(&p);
        Ok(())
    }
}
