//! Hammer (adroit-tasks §5): pick up the hammer and drive the nail into the board.

use super::{dist, uniform, ObsWriter, Outcome, Task, TaskId};
use crate::rotation::quat2euler;
use rand::RngCore;
use soil_mujoco::{MjError, Model, ObjKind, Sim};
use soil_protocol::{EnvState, StateError};

pub struct Hammer {
    grasp: usize,     // site S_grasp
    object: usize,    // body Object (the hammer)
    tool: usize,      // site tool (hammer head)
    nail_head: usize, // site S_target
    goal: usize,      // site nail_goal
    board: usize,     // body nail_board (randomized)
    touch: usize,     // sensordata address of S_nail
}

impl Hammer {
    pub fn bind(m: &Model) -> Result<Self, MjError> {
        let sensor = m.id(ObjKind::Sensor, "S_nail")?;
        Ok(Hammer {
            grasp: m.id(ObjKind::Site, "S_grasp")?,
            object: m.id(ObjKind::Body, "Object")?,
            tool: m.id(ObjKind::Site, "tool")?,
            nail_head: m.id(ObjKind::Site, "S_target")?,
            goal: m.id(ObjKind::Site, "nail_goal")?,
            board: m.id(ObjKind::Body, "nail_board")?,
            touch: m.sensor_adr()[sensor] as usize,
        })
    }
}

impl Task for Hammer {
    fn id(&self) -> TaskId {
        TaskId::Hammer
    }

    fn obs_dim(&self) -> usize {
        46
    }

    fn randomize(&self, m: &mut Model, rng: &mut dyn RngCore) {
        m.body_pos_mut()[3 * self.board + 2] = uniform(rng, 0.1, 0.25);
    }

    fn observe(&self, sim: &Sim, out: &mut [f64]) {
        let mut vel = [0.0; 6];
        for (v, q) in vel.iter_mut().zip(&sim.qvel()[27..33]) {
            *v = q.clamp(-1.0, 1.0);
        }
        ObsWriter::new(out)
            .put(&sim.qpos()[..27])
            .put(&vel)
            .put(&sim.site_pos_world(self.grasp))
            .put(&sim.body_xpos(self.object))
            .put(&quat2euler(sim.body_xquat(self.object)))
            .put(&sim.site_pos_world(self.nail_head))
            .put(&[sim.sensordata()[self.touch].clamp(-1.0, 1.0)])
            .done();
    }

    fn evaluate(&self, sim: &Sim) -> Outcome {
        let p = sim.site_pos_world(self.grasp);
        let o = sim.body_xpos(self.object);
        let tool = sim.site_pos_world(self.tool);
        let nail = sim.site_pos_world(self.nail_head);
        let g = dist(nail, sim.site_pos_world(self.goal));
        let qvel_norm = sim.qvel().iter().map(|v| v * v).sum::<f64>().sqrt();
        let mut r = -0.1 * dist(p, o) - dist(tool, nail) - 10.0 * g - 0.01 * qvel_norm;
        if o[2] > 0.04 && tool[2] > 0.04 {
            r += 2.0;
        }
        if g < 0.02 {
            r += 25.0;
        }
        if g < 0.01 {
            r += 75.0;
        }
        Outcome {
            reward: r,
            goal_achieved: g < 0.01,
            done: false,
        }
    }

    fn get_state(&self, sim: &Sim) -> EnvState {
        let mut s = EnvState::default();
        s.insert("qpos", sim.qpos());
        s.insert("qvel", sim.qvel());
        s.insert(
            "board_pos",
            &sim.model().body_pos()[3 * self.board..3 * self.board + 3],
        );
        s.insert("target_pos", sim.site_pos_world(self.nail_head)); // informational, never read
        s
    }

    fn set_model_state(&self, m: &mut Model, s: &EnvState) -> Result<(), StateError> {
        let b = s.get3("board_pos")?;
        m.body_pos_mut()[3 * self.board..3 * self.board + 3].copy_from_slice(&b);
        Ok(())
    }
}
