//! Where the hand_dapg data is (`--data`, `$SOIL_DATA`, else `../shared/data/dapg`), and how
//! policies are read from it. The layout is hand_dapg's `dapg/` folder, read as is:
//! `policies/<task>-v0.{json,pickle}` and `demonstrations/<task>-v0_demos.pickle`.

use anyhow::{bail, Context, Result};
use soil_actor::TaskId;
use soil_nn::GaussianPolicy;
use std::path::{Path, PathBuf};

pub const ENV_VAR: &str = "SOIL_DATA";

const HOW_TO_GET: &str =
    "get it with `git clone https://github.com/aravindr93/hand_dapg` and pass \
    `--data hand_dapg/dapg` (or set SOIL_DATA to that folder)";

/// Candidate folders when neither `--data` nor `$SOIL_DATA` is given, nearest first.
fn defaults() -> Vec<PathBuf> {
    vec![
        PathBuf::from("../shared/data/dapg"),
        PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/dapg"),
    ]
}

/// Resolves the data folder: the flag, else the environment variable, else the first default
/// that exists. An explicit choice that does not exist is an error, never a silent fallback.
pub fn data_dir(flag: Option<&Path>) -> Result<PathBuf> {
    if let Some(p) = flag {
        return check(p, "--data");
    }
    if let Some(p) = std::env::var_os(ENV_VAR) {
        return check(Path::new(&p), ENV_VAR);
    }
    match defaults().into_iter().find(|p| p.is_dir()) {
        Some(p) => Ok(p),
        None => bail!("no hand_dapg data found (looked for ../shared/data/dapg); {HOW_TO_GET}"),
    }
}

/// Like [`data_dir`], but `None` when nothing is configured: tests and benchmarks skip then.
pub fn data_dir_if_present() -> Option<PathBuf> {
    data_dir(None).ok()
}

fn check(p: &Path, from: &str) -> Result<PathBuf> {
    if p.join("policies").is_dir() || p.join("demonstrations").is_dir() {
        Ok(p.to_path_buf())
    } else {
        bail!(
            "{} (from {from}) has no policies/ or demonstrations/ folder; {HOW_TO_GET}",
            p.display()
        )
    }
}

/// The published expert policy of `task`: the JSON conversion when present, else the pickle.
pub fn expert_policy_path(data: &Path, task: TaskId) -> Result<PathBuf> {
    let stem = data.join("policies").join(task.v0_name());
    for ext in ["json", "pickle"] {
        let p = stem.with_extension(ext);
        if p.is_file() {
            return Ok(p);
        }
    }
    bail!(
        "no expert policy for {task} in {} (expected {}.json or .pickle); {HOW_TO_GET}",
        data.join("policies").display(),
        task.v0_name()
    )
}

/// hand_dapg's demonstration pickle of `task`.
pub fn demos_pickle_path(data: &Path, task: TaskId) -> PathBuf {
    data.join("demonstrations")
        .join(format!("{}_demos.pickle", task.v0_name()))
}

/// Reads a policy from soil's JSON format or from an mjrl pickle (told apart by content).
pub fn load_policy(path: &Path) -> Result<GaussianPolicy> {
    let bytes =
        std::fs::read(path).with_context(|| format!("reading policy {}", path.display()))?;
    policy_from_bytes(&bytes, &path.display().to_string())
}

/// [`load_policy`] on a file's bytes; `name` is the file errors name.
pub fn policy_from_bytes(bytes: &[u8], name: &str) -> Result<GaussianPolicy> {
    let policy = if bytes.first() == Some(&0x80) {
        let w = soil_pickle::hand_dapg::read_policy(bytes)
            .with_context(|| format!("{name}: not a readable mjrl policy pickle"))?;
        GaussianPolicy::from_parts(
            &layer_sizes(&w),
            w.layers.into_iter().map(|l| (l.weight, l.bias)).collect(),
            w.log_std,
            w.min_log_std,
            w.in_shift,
            w.in_scale,
            w.out_shift,
            w.out_scale,
        )
        .with_context(|| format!("{name}: invalid policy"))?
    } else {
        let text = std::str::from_utf8(bytes)
            .with_context(|| format!("{name}: neither JSON nor a pickle"))?;
        GaussianPolicy::from_json_str(text).with_context(|| format!("{name}: invalid policy"))?
    };
    Ok(policy)
}

fn layer_sizes(w: &soil_pickle::hand_dapg::PolicyWeights) -> Vec<usize> {
    let mut sizes: Vec<usize> = w.layers.first().map(|l| vec![l.in_dim]).unwrap_or_default();
    sizes.extend(w.layers.iter().map(|l| l.out_dim));
    sizes
}

/// Loads a policy and checks that it fits `task`, naming both shapes when it does not.
pub fn load_policy_for(path: &Path, task: TaskId) -> Result<GaussianPolicy> {
    let policy = load_policy(path)?;
    if policy.obs_dim() != task.obs_dim() || policy.act_dim() != task.act_dim() {
        bail!(
            "{}: policy maps {}-dim observations to {}-dim actions, but {task} has {}-dim observations and {}-dim actions",
            path.display(), policy.obs_dim(), policy.act_dim(), task.obs_dim(), task.act_dim()
        );
    }
    Ok(policy)
}
