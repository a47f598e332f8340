//! Runs many work items on a few threads in this process, each thread with its own
//! environment. Results come back ordered by position in `items`, so the output does not
//! depend on the number of threads or on scheduling.

use crate::rollout::{rollout, RolloutError, Scratch};
use crate::{EnvError, EnvSpec, TaskId};
use soil_nn::GaussianPolicy;
use soil_protocol::{Trajectory, WorkItem};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// A pool of environments of one task, reused across calls (loading a model costs ~20 ms).
pub struct LocalRunner {
    task: TaskId,
    envs: Vec<Mutex<(crate::Env, Scratch)>>,
}

impl LocalRunner {
    pub fn new(spec: &EnvSpec, threads: usize) -> Result<LocalRunner, EnvError> {
        let envs = (0..threads.max(1))
            .map(|_| spec.build().map(|e| Mutex::new((e, Scratch::default()))))
            .collect::<Result<_, _>>()?;
        Ok(LocalRunner {
            task: spec.task,
            envs,
        })
    }

    pub fn task(&self) -> TaskId {
        self.task
    }

    pub fn threads(&self) -> usize {
        self.envs.len()
    }

    /// Rolls out every item; `on_done` is called once per finished episode (progress bars).
    /// Each result is that item's trajectory or its error; none is dropped or reordered.
    pub fn run(
        &self,
        policy: &GaussianPolicy,
        policy_version: u32,
        items: &[WorkItem],
        on_done: &(dyn Fn(&Result<Trajectory, RolloutError>) + Sync),
    ) -> Vec<Result<Trajectory, RolloutError>> {
        let next = AtomicUsize::new(0);
        let results: Vec<Mutex<Option<Result<Trajectory, RolloutError>>>> =
            items.iter().map(|_| Mutex::new(None)).collect();
        std::thread::scope(|scope| {
            for slot in &self.envs {
                scope.spawn(|| {
                    let mut guard = slot.lock().unwrap();
                    let (env, scratch) = &mut *guard;
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(&item) = items.get(i) else { break };
                        let r = rollout(env, policy, policy_version, item, scratch);
                        on_done(&r);
                        *results[i].lock().unwrap() = Some(r);
                    }
                });
            }
        });
        results
            .into_iter()
            .map(|r| r.into_inner().unwrap().expect("every item ran"))
            .collect()
    }
}
