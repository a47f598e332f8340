//! The learner's serialised state (checkpoints): format 2 keeps the configuration as JSON so
//! that keys added later leave old checkpoints readable; format 1 (positional postcard, before
//! `input_transform` and the TRPO step) is still read.

use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use soil_nn::Adam;

use super::{Learner, Scratch};
use crate::baseline::{BaselineConfig, MlpBaseline};
use crate::batch::SampleBatch;
use crate::bc::BcConfig;
use crate::config::{Algorithm, InputTransform, LearnerConfig};
use crate::npg::NpgConfig;
use crate::policy_state::PolicyState;
use crate::ppo::PpoConfig;
use crate::LearnerError;

/// The learner's state; `C` is how the configuration is encoded: [`ConfigJson`] from format 2
/// on, positional postcard in format 1.
#[derive(Serialize, Deserialize)]
struct StateOf<C> {
    cfg: C,
    obs_dim: usize,
    act_dim: usize,
    policy: PolicyState,
    baseline: MlpBaseline,
    ppo_adam: Adam,
    rng: Pcg64,
    vf_rng: Pcg64,
    k: u64,
    running_score: Option<f64>,
    updates: u64,
}

type LearnerState = StateOf<ConfigJson>;

/// The configuration as a JSON string inside the postcard checkpoint: JSON names its fields, so
/// a key added to [`LearnerConfig`] later (with its `serde(default)`) leaves older checkpoints
/// readable, which postcard's positional encoding cannot do.
struct ConfigJson(LearnerConfig);

impl Serialize for ConfigJson {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(&serde_json::to_string(&self.0).map_err(serde::ser::Error::custom)?)
    }
}

impl<'de> Deserialize<'de> for ConfigJson {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        serde_json::from_str(&text)
            .map(ConfigJson)
            .map_err(serde::de::Error::custom)
    }
}

/// [`LearnerConfig`] as format 1 encoded it (before `input_transform`).
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct ConfigV1 {
    algorithm: Algorithm,
    gamma: f64,
    gae_lambda: f64,
    policy_hidden: Vec<usize>,
    init_log_std: f64,
    min_log_std: f64,
    lam_0: f64,
    lam_1: f64,
    time_limit_terminal: bool,
    success_threshold: usize,
    parallel_value_fit: bool,
    npg: NpgConfigV1,
    baseline: BaselineConfig,
    ppo: PpoConfig,
    bc: BcConfig,
}

/// [`NpgConfig`] as format 1 encoded it (before the TRPO step).
#[derive(Deserialize)]
#[cfg_attr(test, derive(Serialize))]
struct NpgConfigV1 {
    delta: f64,
    cg_iters: usize,
    damping: f64,
    cg_tol: f64,
}

impl From<NpgConfigV1> for NpgConfig {
    fn from(c: NpgConfigV1) -> Self {
        NpgConfig {
            delta: c.delta,
            cg_iters: c.cg_iters,
            damping: c.damping,
            cg_tol: c.cg_tol,
            ..NpgConfig::default()
        }
    }
}

impl<C> StateOf<C> {
    fn map_cfg<D>(self, f: impl FnOnce(C) -> D) -> StateOf<D> {
        let StateOf {
            cfg,
            obs_dim,
            act_dim,
            policy,
            baseline,
            ppo_adam,
            rng,
            vf_rng,
            k,
            running_score,
            updates,
        } = self;
        StateOf {
            cfg: f(cfg),
            obs_dim,
            act_dim,
            policy,
            baseline,
            ppo_adam,
            rng,
            vf_rng,
            k,
            running_score,
            updates,
        }
    }
}

impl From<ConfigV1> for LearnerConfig {
    fn from(c: ConfigV1) -> Self {
        let ConfigV1 {
            algorithm,
            gamma,
            gae_lambda,
            policy_hidden,
            init_log_std,
            min_log_std,
            lam_0,
            lam_1,
            time_limit_terminal,
            success_threshold,
            parallel_value_fit,
            npg,
            baseline,
            ppo,
            bc,
        } = c;
        LearnerConfig {
            algorithm,
            gamma,
            gae_lambda,
            policy_hidden,
            init_log_std,
            min_log_std,
            lam_0,
            lam_1,
            time_limit_terminal,
            success_threshold,
            parallel_value_fit,
            npg: npg.into(),
            baseline,
            ppo,
            bc,
            input_transform: InputTransform::Identity,
            bc_warm_start: false,
            bc_warm_rounds: 1,
        }
    }
}

/// Leading bytes of a learner checkpoint (format 2; [`CHECKPOINT_MAGIC_V1`] is still read).
pub const CHECKPOINT_MAGIC: &[u8; 8] = b"SOILLRN2";
/// Format 1: the configuration in positional postcard.
pub const CHECKPOINT_MAGIC_V1: &[u8; 8] = b"SOILLRN1";

impl Learner {
    fn state(&self) -> LearnerState {
        assert!(
            !self.fit_pending,
            "Learner: checkpoint between try_update_policy and fit_baseline"
        );
        LearnerState {
            cfg: ConfigJson(self.cfg.clone()),
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            policy: PolicyState::of(&self.policy),
            baseline: self.baseline.clone(),
            ppo_adam: self.ppo_adam.clone(),
            rng: self.rng.clone(),
            vf_rng: self.vf_rng.clone(),
            k: self.k,
            running_score: self.running_score,
            updates: self.updates,
        }
    }

    fn from_state(s: LearnerState) -> Result<Self, LearnerError> {
        let s = s.map_cfg(|c| c.0);
        let bad = |m: String| LearnerError::Checkpoint(m);
        s.cfg.validate()?;
        let policy = s.policy.build().map_err(|e| bad(format!("policy: {e}")))?;
        if policy.obs_dim() != s.obs_dim
            || policy.act_dim() != s.act_dim
            || s.baseline.input_dim() != s.obs_dim + crate::baseline::TIME_FEATURES
            || s.ppo_adam.num_params() != policy.num_params()
            || s.baseline.optimizer().num_params() != s.baseline.net().num_params()
        {
            return Err(bad("inconsistent dimensions in learner checkpoint".into()));
        }
        Ok(Self {
            obs_dim: s.obs_dim,
            act_dim: s.act_dim,
            policy,
            baseline: s.baseline,
            ppo_adam: s.ppo_adam,
            rng: s.rng,
            vf_rng: s.vf_rng,
            k: s.k,
            running_score: s.running_score,
            updates: s.updates,
            scratch: Scratch {
                batch: SampleBatch::new(s.obs_dim, s.act_dim),
                ..Scratch::default()
            },
            fit_pending: false,
            share_pending: None,
            cfg: s.cfg,
        })
    }

    /// The full learner state as bytes (`SOILLRN2` + postcard): configuration (as JSON), policy (θ,
    /// transforms, clamp), baseline and its Adam state, PPO's Adam state, both RNG states, k,
    /// the running score and the update count.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = CHECKPOINT_MAGIC.to_vec();
        out.extend(
            postcard::to_allocvec(&self.state())
                .expect("postcard encoding of plain data cannot fail"),
        );
        out
    }

    /// Restore a learner written by [`Learner::to_bytes`]; the next update of the restored
    /// learner is bit-identical to the original's.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, LearnerError> {
        let bad = |m: String| LearnerError::Checkpoint(m);
        fn read<'a, T: Deserialize<'a>>(body: &'a [u8]) -> Result<T, LearnerError> {
            let (s, rest): (T, _) = postcard::take_from_bytes(body).map_err(|e| {
                LearnerError::Checkpoint(format!("corrupt learner checkpoint: {e}"))
            })?;
            if !rest.is_empty() {
                return Err(LearnerError::Checkpoint(format!(
                    "corrupt learner checkpoint: {} trailing bytes",
                    rest.len()
                )));
            }
            Ok(s)
        }
        let (magic, body) = bytes.split_at(CHECKPOINT_MAGIC.len().min(bytes.len()));
        if magic == CHECKPOINT_MAGIC {
            Self::from_state(read::<LearnerState>(body)?)
        } else if magic == CHECKPOINT_MAGIC_V1 {
            let s = read::<StateOf<ConfigV1>>(body)?;
            Self::from_state(s.map_cfg(|c| ConfigJson(c.into())))
        } else {
            Err(bad(
                "not a learner checkpoint (no SOILLRN2 or SOILLRN1 header)".into(),
            ))
        }
    }
}

/// The same state as [`Learner::to_bytes`], for embedding a learner in a larger serde structure.
impl Serialize for Learner {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.state().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Learner {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        Learner::from_state(LearnerState::deserialize(d)?).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A format-1 checkpoint (what every run before `input_transform` wrote) still restores.
    #[test]
    fn format_1_checkpoints_are_read() {
        let mut cfg = LearnerConfig::default();
        cfg.lam_0 = 0.1;
        let learner = Learner::new(cfg, 5, 3, 9);
        let v1 = learner.state().map_cfg(|c| {
            let LearnerConfig {
                algorithm,
                gamma,
                gae_lambda,
                policy_hidden,
                init_log_std,
                min_log_std,
                lam_0,
                lam_1,
                time_limit_terminal,
                success_threshold,
                parallel_value_fit,
                npg,
                baseline,
                ppo,
                bc,
                ..
            } = c.0;
            ConfigV1 {
                algorithm,
                gamma,
                gae_lambda,
                policy_hidden,
                init_log_std,
                min_log_std,
                lam_0,
                lam_1,
                time_limit_terminal,
                success_threshold,
                parallel_value_fit,
                npg: NpgConfigV1 {
                    delta: npg.delta,
                    cg_iters: npg.cg_iters,
                    damping: npg.damping,
                    cg_tol: npg.cg_tol,
                },
                baseline,
                ppo,
                bc,
            }
        });
        let mut bytes = CHECKPOINT_MAGIC_V1.to_vec();
        bytes.extend(postcard::to_allocvec(&v1).unwrap());
        let restored = Learner::from_bytes(&bytes).unwrap();
        assert_eq!(restored.to_bytes(), learner.to_bytes());
        assert_eq!(restored.config().lam_0, 0.1);
        let err = Learner::from_bytes(b"SOILLRN9....")
            .unwrap_err()
            .to_string();
        assert!(err.contains("not a learner checkpoint"), "{err}");
    }

    #[test]
    fn the_input_transform_round_trips_through_a_checkpoint() {
        let cfg = LearnerConfig {
            input_transform: InputTransform::DemoStates,
            ..LearnerConfig::default()
        };
        let learner = Learner::new(cfg, 5, 3, 9);
        let restored = Learner::from_bytes(&learner.to_bytes()).unwrap();
        assert_eq!(
            restored.config().input_transform,
            InputTransform::DemoStates
        );
        // TOML (the run's config.toml) omits the default and names the other
        let text = |t| {
            toml::to_string(&LearnerConfig {
                input_transform: t,
                ..LearnerConfig::default()
            })
            .unwrap()
        };
        assert!(!text(InputTransform::Identity).contains("input_transform"));
        assert!(text(InputTransform::DemoStates).contains("input_transform = \"demo_states\""));
    }
}
