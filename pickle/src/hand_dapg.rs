//! hand_dapg's files as plain, validated structs.
//!
//! * Demonstrations (`dapg/demonstrations/<task>_demos.pickle`): a list of dicts with
//!   `observations` (T, obs_dim), `actions` (T, act_dim), `rewards` (T,) and
//!   `init_state_dict` (name -> array), all float64 numpy arrays.
//! * Policies (`dapg/policies/<task>.pickle`): a pickled mjrl `GaussianMLP`. The network is
//!   `model` (an mjrl `FCNetwork`: `fc_layers`, a `ModuleList` of `Linear` whose
//!   `_parameters` hold `weight` (out, in) and `bias` (out,)), the Gaussian's `log_std` and
//!   `min_log_std`. The normalization the network applies is the tensors `model.in_shift`,
//!   `model.in_scale`, `model.out_shift`, `model.out_scale` (float32, what mjrl's forward
//!   uses); `model.transformations` holds the float64 numpy arrays they were made from (None
//!   for pen) and is only a fallback. `old_model` / `old_log_std` / `old_params` (the
//!   previous iterate kept for the trust-region step) and `trainable_params` are ignored.
//!
//! Paths are not known here; callers add the file name to errors.

use thiserror::Error;

use crate::error::PickleError;
use crate::globals;
use crate::limits::Limits;
use crate::value::Value;
use crate::Unpickler;

/// Why a hand_dapg file could not be read.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum HandDapgError {
    /// The file is not a readable pickle.
    #[error(transparent)]
    Pickle(#[from] PickleError),
    /// The pickle does not have the expected structure.
    #[error("{0}")]
    Format(String),
    /// A NaN or infinity in the data.
    #[error("{what}: non-finite value {value} at {position}")]
    NonFinite {
        what: String,
        position: String,
        value: f64,
    },
}

type Result<T> = std::result::Result<T, HandDapgError>;

fn fmt_err(msg: impl Into<String>) -> HandDapgError {
    HandDapgError::Format(msg.into())
}

/// A row-major matrix.
#[derive(Debug, Clone, PartialEq)]
pub struct Array2 {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f64>,
}

impl Array2 {
    /// Row `i` (panics if out of range, like slice indexing).
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    pub fn rows_iter(&self) -> impl Iterator<Item = &[f64]> {
        self.data.chunks_exact(self.cols.max(1)).take(self.rows)
    }
}

/// One demonstration episode of T steps.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoEpisode {
    /// (T, obs_dim).
    pub observations: Array2,
    /// (T, act_dim), if the file has actions.
    pub actions: Option<Array2>,
    /// T rewards.
    pub rewards: Vec<f64>,
    /// `init_state_dict` in file order (door: door_body_pos, qpos, qvel), arrays flattened.
    pub init_state: Vec<(String, Vec<f64>)>,
}

/// One affine layer `y = W x + b`.
#[derive(Debug, Clone, PartialEq)]
pub struct Layer {
    pub out_dim: usize,
    pub in_dim: usize,
    /// Row-major out × in.
    pub weight: Vec<f64>,
    pub bias: Vec<f64>,
}

/// The weights of an mjrl `GaussianMLP` (tanh after every layer but the last). Mean action:
/// `x = (obs - in_shift) / (in_scale + 1e-8)`, `x = tanh(W x + b)` for all but the last layer,
/// `mean = (W x + b) * out_scale + out_shift`; log_std is clamped below at `min_log_std`.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyWeights {
    /// Input layer first.
    pub layers: Vec<Layer>,
    pub log_std: Vec<f64>,
    pub min_log_std: f64,
    pub in_shift: Vec<f64>,
    pub in_scale: Vec<f64>,
    pub out_shift: Vec<f64>,
    pub out_scale: Vec<f64>,
}

impl PolicyWeights {
    pub fn obs_dim(&self) -> usize {
        self.layers.first().map_or(0, |l| l.in_dim)
    }

    pub fn act_dim(&self) -> usize {
        self.layers.last().map_or(0, |l| l.out_dim)
    }

    /// Layer sizes, e.g. `[39, 32, 32, 28]`.
    pub fn layer_sizes(&self) -> Vec<usize> {
        let mut s: Vec<usize> = self.layers.iter().map(|l| l.in_dim).collect();
        s.extend(self.layers.last().map(|l| l.out_dim));
        s
    }
}

// ---------------------------------------------------------------------------------------
// Demonstrations

/// Read a demonstrations pickle with the default limits. Only numpy globals are accepted.
pub fn read_demos(bytes: &[u8]) -> Result<Vec<DemoEpisode>> {
    read_demos_with(bytes, &Limits::default())
}

pub fn read_demos_with(bytes: &[u8], limits: &Limits) -> Result<Vec<DemoEpisode>> {
    let v = Unpickler::new()
        .with_limits(*limits)
        .with_allowed_globals(globals::numpy_allow_list())
        .load(bytes)?;
    demos_from_value(v)
}

/// Validate and convert an already decoded demonstrations value.
pub fn demos_from_value(v: Value) -> Result<Vec<DemoEpisode>> {
    let episodes = match v {
        Value::List(e) | Value::Tuple(e) => e,
        other => {
            return Err(fmt_err(format!(
                "expected a list of episode dicts at the top level, got {}",
                other.describe()
            )))
        }
    };
    if episodes.is_empty() {
        return Err(fmt_err("the demonstrations list is empty"));
    }
    let mut out: Vec<DemoEpisode> = Vec::with_capacity(episodes.len());
    for (i, ep) in episodes.into_iter().enumerate() {
        let ep = episode(i, ep)?;
        if let Some(first) = out.first() {
            if ep.observations.cols != first.observations.cols {
                return Err(fmt_err(format!(
                    "episode {i}: observations have {} columns, episode 0 has {}",
                    ep.observations.cols, first.observations.cols
                )));
            }
            let (a, b) = (
                ep.actions.as_ref().map(|a| a.cols),
                first.actions.as_ref().map(|a| a.cols),
            );
            if a != b {
                return Err(fmt_err(format!(
                    "episode {i}: actions have {} columns, episode 0 has {}",
                    cols(a),
                    cols(b)
                )));
            }
        }
        out.push(ep);
    }
    Ok(out)
}

fn cols(c: Option<usize>) -> String {
    c.map_or_else(|| "no actions (0)".to_string(), |c| c.to_string())
}

/// Remove and return the value of string key `key` (the last one, as Python keeps).
fn take(dict: &mut Vec<(Value, Value)>, key: &str) -> Option<Value> {
    let i = dict.iter().rposition(|(k, _)| k.as_str() == Some(key))?;
    Some(dict.swap_remove(i).1)
}

fn episode(i: usize, ep: Value) -> Result<DemoEpisode> {
    let mut d = match ep {
        Value::Dict(d) => d,
        other => {
            return Err(fmt_err(format!(
                "episode {i}: expected a dict, got {}",
                other.describe()
            )))
        }
    };
    let mut require = |key: &str| {
        take(&mut d, key).ok_or_else(|| fmt_err(format!("missing key '{key}' in episode {i}")))
    };
    let observations = array2(
        require("observations")?,
        &format!("episode {i} 'observations'"),
    )?;
    let rewards_v = require("rewards")?;
    let init_v = require("init_state_dict")?;
    let actions = match take(&mut d, "actions") {
        None | Some(Value::None) => None,
        Some(a) => Some(array2(a, &format!("episode {i} 'actions'"))?),
    };
    let t = observations.rows;
    if t == 0 {
        return Err(fmt_err(format!("episode {i}: 'observations' has no rows")));
    }
    if let Some(a) = &actions {
        if a.rows != t {
            return Err(fmt_err(format!(
                "episode {i}: {} actions but {t} observations",
                a.rows
            )));
        }
    }
    let rewards = rewards(rewards_v, &format!("episode {i} 'rewards'"))?;
    if rewards.len() != t {
        return Err(fmt_err(format!(
            "episode {i}: {} rewards but {t} observations",
            rewards.len()
        )));
    }
    let init_state = init_state(i, init_v)?;

    check_finite(
        &observations.data,
        observations.cols,
        &format!("episode {i} 'observations'"),
    )?;
    if let Some(a) = &actions {
        check_finite(&a.data, a.cols, &format!("episode {i} 'actions'"))?;
    }
    check_finite(&rewards, 0, &format!("episode {i} 'rewards'"))?;
    for (k, v) in &init_state {
        check_finite(v, 0, &format!("episode {i} 'init_state_dict'['{k}']"))?;
    }
    Ok(DemoEpisode {
        observations,
        actions,
        rewards,
        init_state,
    })
}

/// Shape and data of a numeric value (array, tensor, number, or list of numbers).
fn numeric(v: Value, what: &str) -> Result<(Vec<usize>, Vec<f64>)> {
    match v {
        Value::Array(a) => Ok((a.shape, a.data)),
        Value::Tensor(t) => Ok((t.shape, t.data)),
        Value::Float(_) | Value::Int(_) | Value::Bool(_) => {
            Ok((vec![], vec![v.as_f64().unwrap_or(f64::NAN)]))
        }
        Value::List(items) | Value::Tuple(items) => {
            let n = items.len();
            let data = items
                .iter()
                .map(|x| {
                    x.as_f64().ok_or_else(|| {
                        fmt_err(format!("{what}: expected numbers, found {}", x.describe()))
                    })
                })
                .collect::<Result<Vec<f64>>>()?;
            Ok((vec![n], data))
        }
        other => Err(fmt_err(format!(
            "{what}: expected an array, got {}",
            other.describe()
        ))),
    }
}

fn array2(v: Value, what: &str) -> Result<Array2> {
    match numeric(v, what)? {
        (shape, data) if shape.len() == 2 => Ok(Array2 {
            rows: shape[0],
            cols: shape[1],
            data,
        }),
        (shape, _) => Err(fmt_err(format!(
            "{what}: expected a 2-D array, got shape {shape:?}"
        ))),
    }
}

/// Rewards: (T,) or (T, 1).
fn rewards(v: Value, what: &str) -> Result<Vec<f64>> {
    match numeric(v, what)? {
        (shape, data) if shape.len() == 1 || (shape.len() == 2 && shape[1] == 1) => Ok(data),
        (shape, _) => Err(fmt_err(format!(
            "{what}: expected a 1-D array, got shape {shape:?}"
        ))),
    }
}

fn init_state(i: usize, v: Value) -> Result<Vec<(String, Vec<f64>)>> {
    let d = match v {
        Value::Dict(d) => d,
        other => {
            return Err(fmt_err(format!(
                "episode {i} 'init_state_dict': expected a dict, got {}",
                other.describe()
            )))
        }
    };
    d.into_iter()
        .map(|(k, v)| {
            let Value::Str(k) = k else {
                return Err(fmt_err(format!(
                    "episode {i} 'init_state_dict': key is a {}, not a str",
                    k.describe()
                )));
            };
            let (_, data) = numeric(v, &format!("episode {i} 'init_state_dict'['{k}']"))?;
            Ok((k, data))
        })
        .collect()
}

fn check_finite(data: &[f64], cols: usize, what: &str) -> Result<()> {
    match data.iter().position(|x| !x.is_finite()) {
        None => Ok(()),
        Some(p) => Err(HandDapgError::NonFinite {
            what: what.to_string(),
            position: match (p.checked_div(cols), p.checked_rem(cols)) {
                (Some(r), Some(c)) => format!("row {r}, column {c}"),
                _ => format!("index {p}"),
            },
            value: data[p],
        }),
    }
}

// ---------------------------------------------------------------------------------------
// Policies

/// Read a policy pickle (mjrl `GaussianMLP`) with the default limits.
pub fn read_policy(bytes: &[u8]) -> Result<PolicyWeights> {
    read_policy_with(bytes, &Limits::default())
}

pub fn read_policy_with(bytes: &[u8], limits: &Limits) -> Result<PolicyWeights> {
    let v = Unpickler::new().with_limits(*limits).load(bytes)?;
    policy_from_value(&v)
}

fn attr<'v>(obj: &'v Value, name: &str, path: &str) -> Result<&'v Value> {
    if obj.state().and_then(Value::as_dict).is_none() {
        return Err(fmt_err(format!(
            "{path}: expected an object with attributes, got {}",
            obj.describe()
        )));
    }
    obj.attr(name)
        .ok_or_else(|| fmt_err(format!("missing attribute '{name}' of {path}")))
}

fn expect_class(obj: &Value, module: &str, name: &str, path: &str) -> Result<()> {
    if obj.class_name() == Some((module, name)) {
        Ok(())
    } else {
        Err(fmt_err(format!(
            "{path}: expected a {module}.{name}, got {}",
            obj.describe()
        )))
    }
}

/// Shape and data of an array or tensor, by reference.
fn tensor<'v>(v: &'v Value, what: &str) -> Result<(&'v [usize], &'v [f64])> {
    v.as_numeric().ok_or_else(|| {
        fmt_err(format!(
            "{what}: expected a tensor or array, got {}",
            v.describe()
        ))
    })
}

/// Validate and convert an already decoded policy value.
pub fn policy_from_value(v: &Value) -> Result<PolicyWeights> {
    if v.class_name() != Some(("mjrl.policies.gaussian_mlp", "MLP")) {
        return Err(fmt_err(format!(
            "expected an mjrl GaussianMLP (mjrl.policies.gaussian_mlp.MLP) at the top level, got {}",
            v.describe()
        )));
    }
    let model = attr(v, "model", "policy")?;
    expect_class(model, "mjrl.utils.fc_network", "FCNetwork", "policy.model")?;
    let fc = attr(model, "_modules", "policy.model")?
        .get("fc_layers")
        .ok_or_else(|| fmt_err("missing 'fc_layers' in policy.model._modules"))?;
    expect_class(
        fc,
        "torch.nn.modules.container",
        "ModuleList",
        "policy.model.fc_layers",
    )?;
    let mods = attr(fc, "_modules", "policy.model.fc_layers")?
        .as_dict()
        .ok_or_else(|| fmt_err("policy.model.fc_layers._modules is not a dict"))?;
    if mods.is_empty() {
        return Err(fmt_err("policy.model.fc_layers has no layers"));
    }

    let mut layers: Vec<Layer> = Vec::with_capacity(mods.len());
    for (i, (k, lin)) in mods.iter().enumerate() {
        let path = format!("policy.model.fc_layers[{i}]");
        if k.as_str() != Some(i.to_string().as_str()) {
            let key = k
                .as_str()
                .map_or_else(|| k.describe(), |s| format!("'{s}'"));
            return Err(fmt_err(format!(
                "{path}: module key {key}, expected '{i}' (layers out of order?)"
            )));
        }
        expect_class(lin, "torch.nn.modules.linear", "Linear", &path)?;
        let params = attr(lin, "_parameters", &path)?;
        let get = |name: &str| {
            params
                .get(name)
                .ok_or_else(|| fmt_err(format!("missing parameter '{name}' of {path}")))
        };
        let (ws, w) = tensor(get("weight")?, &format!("{path}.weight"))?;
        let (bs, b) = tensor(get("bias")?, &format!("{path}.bias"))?;
        let [out_dim, in_dim] = *ws else {
            return Err(fmt_err(format!(
                "{path}.weight: expected a 2-D tensor, got shape {ws:?}"
            )));
        };
        if bs != [out_dim] {
            return Err(fmt_err(format!(
                "{path}.bias: shape {bs:?}, the weight has {out_dim} outputs"
            )));
        }
        for (name, want) in [("in_features", in_dim), ("out_features", out_dim)] {
            if let Some(n) = lin.attr(name).and_then(Value::as_i64) {
                if usize::try_from(n).ok() != Some(want) {
                    return Err(fmt_err(format!(
                        "{path}: {name} is {n}, the weight says {want}"
                    )));
                }
            }
        }
        if let Some(prev) = layers.last() {
            if prev.out_dim != in_dim {
                return Err(fmt_err(format!(
                    "{path}: takes {in_dim} inputs, the previous layer gives {}",
                    prev.out_dim
                )));
            }
        }
        check_finite(w, in_dim, &format!("{path}.weight"))?;
        check_finite(b, 0, &format!("{path}.bias"))?;
        layers.push(Layer {
            out_dim,
            in_dim,
            weight: w.to_vec(),
            bias: b.to_vec(),
        });
    }
    let obs_dim = layers.first().map_or(0, |l| l.in_dim);
    let act_dim = layers.last().map_or(0, |l| l.out_dim);

    check_nonlinearity(model)?;
    let (ls_shape, log_std) = tensor(attr(v, "log_std", "policy")?, "policy.log_std")?;
    if ls_shape != [act_dim] {
        return Err(fmt_err(format!(
            "policy.log_std: shape {ls_shape:?}, the network has {act_dim} outputs"
        )));
    }
    check_finite(log_std, 0, "policy.log_std")?;
    let min_log_std = attr(v, "min_log_std", "policy")?
        .as_f64()
        .ok_or_else(|| fmt_err("policy.min_log_std is not a number"))?;
    if !min_log_std.is_finite() {
        return Err(HandDapgError::NonFinite {
            what: "policy.min_log_std".into(),
            position: "index 0".into(),
            value: min_log_std,
        });
    }

    let in_shift = transform(model, "in_shift", obs_dim, 0.0)?;
    let in_scale = transform(model, "in_scale", obs_dim, 1.0)?;
    let out_shift = transform(model, "out_shift", act_dim, 0.0)?;
    let out_scale = transform(model, "out_scale", act_dim, 1.0)?;

    // Cross-check the sizes mjrl also records.
    let sizes: Vec<usize> = std::iter::once(obs_dim)
        .chain(layers.iter().map(|l| l.out_dim))
        .collect();
    for (obj, name, path, want) in [
        (v, "n", "policy", obs_dim),
        (v, "m", "policy", act_dim),
        (model, "obs_dim", "policy.model", obs_dim),
        (model, "act_dim", "policy.model", act_dim),
    ] {
        if let Some(n) = obj.attr(name).and_then(Value::as_i64) {
            if usize::try_from(n).ok() != Some(want) {
                return Err(fmt_err(format!(
                    "{path}.{name} is {n}, the layers say {want}"
                )));
            }
        }
    }
    if let Some(ls) = model.attr("layer_sizes").and_then(Value::as_seq) {
        let ls: Vec<Option<i64>> = ls.iter().map(Value::as_i64).collect();
        let want: Vec<Option<i64>> = sizes.iter().map(|&s| i64::try_from(s).ok()).collect();
        if ls != want {
            return Err(fmt_err(format!(
                "policy.model.layer_sizes {ls:?} disagree with the layers {sizes:?}"
            )));
        }
    }

    Ok(PolicyWeights {
        layers,
        log_std: log_std.to_vec(),
        min_log_std,
        in_shift,
        in_scale,
        out_shift,
        out_scale,
    })
}

/// A normalization vector: the `model.<name>` tensor mjrl's forward uses, else the numpy array
/// in `model.transformations`, else the identity default (what mjrl substitutes for None).
fn transform(model: &Value, name: &str, len: usize, default: f64) -> Result<Vec<f64>> {
    let direct = model.attr(name).filter(|x| !matches!(x, Value::None));
    let (what, v) = match direct {
        Some(x) => (format!("policy.model.{name}"), Some(x)),
        None => (
            format!("policy.model.transformations['{name}']"),
            model
                .attr("transformations")
                .and_then(|t| t.get(name))
                .filter(|x| !matches!(x, Value::None)),
        ),
    };
    let Some(v) = v else {
        return Ok(vec![default; len]);
    };
    let (_, data) = tensor(v, &what)?;
    if data.len() != len {
        return Err(fmt_err(format!(
            "{what} has {} values, expected {len}",
            data.len()
        )));
    }
    check_finite(data, 0, &what)?;
    Ok(data.to_vec())
}

/// `model.nonlinearity` is pickled as `getattr(torch._C._VariableFunctions, 'tanh')`; the
/// struct describes tanh networks, so anything else is refused (absent means mjrl's default,
/// tanh).
fn check_nonlinearity(model: &Value) -> Result<()> {
    let Some(nl) = model.attr("nonlinearity") else {
        return Ok(());
    };
    let name = match nl {
        Value::Reduce { callable, args, .. }
            if callable.as_global() == Some(("builtins", "getattr")) =>
        {
            args.as_seq().and_then(|a| a.get(1)).and_then(Value::as_str)
        }
        Value::Global { name, .. } => Some(name.as_str()),
        _ => None,
    };
    match name {
        Some("tanh") => Ok(()),
        Some(other) => Err(fmt_err(format!(
            "policy.model.nonlinearity is '{other}'; only tanh networks are supported"
        ))),
        None => Err(fmt_err(format!(
            "policy.model.nonlinearity: unrecognized {}",
            nl.describe()
        ))),
    }
}
