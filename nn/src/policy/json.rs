//! The expert-policy JSON format (`shared/data/README.md`, spec §1.7) and its validation.

use serde::{Deserialize, Serialize};

/// Errors reading, validating or using a policy.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    /// Not parseable as the policy JSON format.
    #[error("invalid policy JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// A nonlinearity other than `tanh`/`relu`.
    #[error("unknown nonlinearity {0:?} (expected \"tanh\" or \"relu\")")]
    UnknownNonlinearity(String),
    /// Fewer than two layer sizes, or a zero size.
    #[error("layer_sizes {0:?} must have at least two entries, all positive")]
    InvalidLayerSizes(Vec<usize>),
    /// `obs_dim`/`act_dim` disagree with `layer_sizes`.
    #[error("{field} is {value} but layer_sizes {layer_sizes:?} says {expected}")]
    DimField {
        /// `obs_dim` or `act_dim`.
        field: &'static str,
        /// The field's value.
        value: usize,
        /// What layer_sizes implies.
        expected: usize,
        /// The layer sizes.
        layer_sizes: Vec<usize>,
    },
    /// Number of layers disagrees with `layer_sizes`.
    #[error("policy has {got} layers but layer_sizes {layer_sizes:?} says {expected}")]
    LayerCount {
        /// Layers given.
        got: usize,
        /// `layer_sizes.len() − 1`.
        expected: usize,
        /// The layer sizes.
        layer_sizes: Vec<usize>,
    },
    /// A weight matrix of the wrong shape (`layer` is 1-based, as W¹ in the spec).
    #[error("layer {layer} weight is {rows}×{cols} but layer_sizes says {expected_rows}×{expected_cols}")]
    WeightShape {
        /// 1-based layer number.
        layer: usize,
        /// Rows given.
        rows: usize,
        /// Columns given.
        cols: usize,
        /// Expected rows (out).
        expected_rows: usize,
        /// Expected columns (in).
        expected_cols: usize,
    },
    /// Rows of a weight matrix of different lengths.
    #[error("layer {layer} weight row {row} has {len} entries but layer_sizes says {expected}")]
    RaggedWeight {
        /// 1-based layer number.
        layer: usize,
        /// 0-based row.
        row: usize,
        /// Its length.
        len: usize,
        /// Expected length (in).
        expected: usize,
    },
    /// A flat (row-major) weight of the wrong length.
    #[error("layer {layer} weight has {len} entries but layer_sizes says {rows}×{cols} = {}", rows * cols)]
    WeightLen {
        /// 1-based layer number.
        layer: usize,
        /// Entries given.
        len: usize,
        /// Expected rows (out).
        rows: usize,
        /// Expected columns (in).
        cols: usize,
    },
    /// A bias of the wrong length.
    #[error("layer {layer} bias has {len} entries but layer_sizes says {expected}")]
    BiasLen {
        /// 1-based layer number.
        layer: usize,
        /// Entries given.
        len: usize,
        /// Expected (out).
        expected: usize,
    },
    /// A per-dimension vector (log_std, transforms) of the wrong length.
    #[error("{field} has {len} entries but the policy has {expected} {what}")]
    VectorLen {
        /// Field name.
        field: &'static str,
        /// Entries given.
        len: usize,
        /// Expected.
        expected: usize,
        /// "observation dims" or "action dims".
        what: &'static str,
    },
    /// A NaN or infinite number; `field` is the JSON path, e.g. `layers[1].weight[3][7]`.
    #[error("{field} is not finite ({value})")]
    NonFinite {
        /// JSON path of the value.
        field: String,
        /// The value.
        value: f64,
    },
    /// Observation dimension does not match the task.
    #[error("policy expects {expected}-dim observations but the task gives {got}")]
    ObsDim {
        /// The policy's input size.
        expected: usize,
        /// The task's observation size.
        got: usize,
    },
    /// Action dimension does not match the task.
    #[error("policy produces {expected}-dim actions but the task takes {got}")]
    ActDim {
        /// The policy's output size.
        expected: usize,
        /// The task's action size.
        got: usize,
    },
}

/// One layer as `(weight (out×in) row-major, bias)`, the form [`crate::GaussianPolicy::from_parts`] takes.
pub type LayerParts = (Vec<f64>, Vec<f64>);

/// One layer of [`PolicyJson`]: `weight` is `[out][in]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LayerJson {
    /// `[out][in]`.
    #[serde(deserialize_with = "lenient::mat")]
    pub weight: Vec<Vec<f64>>,
    /// `[out]`.
    #[serde(deserialize_with = "lenient::vec")]
    pub bias: Vec<f64>,
}

/// The policy JSON file, field for field (`shared/data/README.md`).
///
/// Reading accepts `NaN`/`Infinity` tokens and `null` numbers only so that validation can
/// reject them naming the field.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyJson {
    /// `relocate-v0`, `pen-v0`, `door-v0`, `hammer-v0` (empty when unknown).
    #[serde(default)]
    pub task: String,
    /// Observation dimension (= `layer_sizes[0]`).
    pub obs_dim: usize,
    /// Action dimension (= last layer size).
    pub act_dim: usize,
    /// e.g. `[39, 32, 32, 28]`.
    pub layer_sizes: Vec<usize>,
    /// `tanh` (applied after every layer but the last).
    pub nonlinearity: String,
    /// Input layer first.
    pub layers: Vec<LayerJson>,
    /// Per-action log standard deviation.
    #[serde(deserialize_with = "lenient::vec")]
    pub log_std: Vec<f64>,
    /// Clamp for log_std (−3).
    #[serde(deserialize_with = "lenient::one")]
    pub min_log_std: f64,
    /// Input shift.
    #[serde(deserialize_with = "lenient::vec")]
    pub in_shift: Vec<f64>,
    /// Input scale (the forward pass divides by in_scale + 1e-8).
    #[serde(deserialize_with = "lenient::vec")]
    pub in_scale: Vec<f64>,
    /// Output shift.
    #[serde(deserialize_with = "lenient::vec")]
    pub out_shift: Vec<f64>,
    /// Output scale.
    #[serde(deserialize_with = "lenient::vec")]
    pub out_scale: Vec<f64>,
}

pub(crate) fn check_finite(field: &str, v: &[f64]) -> Result<(), PolicyError> {
    match v.iter().position(|x| !x.is_finite()) {
        Some(i) => Err(PolicyError::NonFinite {
            field: format!("{field}[{i}]"),
            value: v[i],
        }),
        None => Ok(()),
    }
}

pub(crate) fn check_len(
    field: &'static str,
    v: &[f64],
    expected: usize,
    what: &'static str,
) -> Result<(), PolicyError> {
    if v.len() != expected {
        return Err(PolicyError::VectorLen {
            field,
            len: v.len(),
            expected,
            what,
        });
    }
    check_finite(field, v)
}

pub(crate) fn check_layer_sizes(sizes: &[usize]) -> Result<(), PolicyError> {
    if sizes.len() < 2 || sizes.contains(&0) {
        return Err(PolicyError::InvalidLayerSizes(sizes.to_vec()));
    }
    Ok(())
}

impl PolicyJson {
    /// Check shapes and finiteness; on success returns the flat row-major layers.
    pub(crate) fn validated_layers(&self) -> Result<Vec<LayerParts>, PolicyError> {
        if crate::Activation::from_name(&self.nonlinearity).is_none() {
            return Err(PolicyError::UnknownNonlinearity(self.nonlinearity.clone()));
        }
        let sizes = &self.layer_sizes;
        check_layer_sizes(sizes)?;
        if self.obs_dim != sizes[0] {
            return Err(PolicyError::DimField {
                field: "obs_dim",
                value: self.obs_dim,
                expected: sizes[0],
                layer_sizes: sizes.clone(),
            });
        }
        let last = *sizes.last().unwrap();
        if self.act_dim != last {
            return Err(PolicyError::DimField {
                field: "act_dim",
                value: self.act_dim,
                expected: last,
                layer_sizes: sizes.clone(),
            });
        }
        if self.layers.len() != sizes.len() - 1 {
            return Err(PolicyError::LayerCount {
                got: self.layers.len(),
                expected: sizes.len() - 1,
                layer_sizes: sizes.clone(),
            });
        }
        let mut flat = Vec::with_capacity(self.layers.len());
        for (l, layer) in self.layers.iter().enumerate() {
            let (n_in, n_out) = (sizes[l], sizes[l + 1]);
            let rows = layer.weight.len();
            let cols = layer.weight.first().map_or(0, Vec::len);
            if let Some(r) = layer.weight.iter().position(|row| row.len() != cols) {
                return Err(PolicyError::RaggedWeight {
                    layer: l + 1,
                    row: r,
                    len: layer.weight[r].len(),
                    expected: n_in,
                });
            }
            if rows != n_out || cols != n_in {
                return Err(PolicyError::WeightShape {
                    layer: l + 1,
                    rows,
                    cols,
                    expected_rows: n_out,
                    expected_cols: n_in,
                });
            }
            if layer.bias.len() != n_out {
                return Err(PolicyError::BiasLen {
                    layer: l + 1,
                    len: layer.bias.len(),
                    expected: n_out,
                });
            }
            for (r, row) in layer.weight.iter().enumerate() {
                if let Some(c) = row.iter().position(|x| !x.is_finite()) {
                    return Err(PolicyError::NonFinite {
                        field: format!("layers[{l}].weight[{r}][{c}]"),
                        value: row[c],
                    });
                }
            }
            check_finite(&format!("layers[{l}].bias"), &layer.bias)?;
            flat.push((layer.weight.concat(), layer.bias.clone()));
        }
        check_len("log_std", &self.log_std, last, "action dims")?;
        if !self.min_log_std.is_finite() {
            return Err(PolicyError::NonFinite {
                field: "min_log_std".into(),
                value: self.min_log_std,
            });
        }
        check_len("in_shift", &self.in_shift, sizes[0], "observation dims")?;
        check_len("in_scale", &self.in_scale, sizes[0], "observation dims")?;
        check_len("out_shift", &self.out_shift, last, "action dims")?;
        check_len("out_scale", &self.out_scale, last, "action dims")?;
        Ok(flat)
    }

    /// Parse, accepting bare `NaN`/`Infinity`/`-Infinity` tokens (as Python's `json` writes
    /// them) so that validation can name the offending field.
    pub fn parse(s: &str) -> Result<Self, PolicyError> {
        match serde_json::from_str::<PolicyJson>(s) {
            Ok(j) => Ok(j),
            Err(e) => match quote_nonfinite_tokens(s) {
                Some(fixed) => serde_json::from_str(&fixed).map_err(|_| PolicyError::Json(e)),
                None => Err(PolicyError::Json(e)),
            },
        }
    }
}

/// Rewrites bare `NaN`, `Infinity`, `-Infinity` tokens outside strings as JSON strings.
/// Returns None if there were none.
fn quote_nonfinite_tokens(s: &str) -> Option<String> {
    let b = s.as_bytes();
    let mut out = String::with_capacity(s.len() + 16);
    let (mut in_str, mut esc, mut changed) = (false, false, false);
    let mut i = 0;
    let mut last = 0;
    while i < b.len() {
        let c = b[i];
        if in_str {
            if esc {
                esc = false;
            } else if c == b'\\' {
                esc = true;
            } else if c == b'"' {
                in_str = false;
            }
            i += 1;
            continue;
        }
        if c == b'"' {
            in_str = true;
            i += 1;
            continue;
        }
        let tok = ["-Infinity", "Infinity", "NaN"]
            .into_iter()
            .find(|t| b[i..].starts_with(t.as_bytes()));
        if let Some(t) = tok {
            out.push_str(&s[last..i]);
            out.push('"');
            out.push_str(t);
            out.push('"');
            i += t.len();
            last = i;
            changed = true;
        } else {
            i += 1;
        }
    }
    if !changed {
        return None;
    }
    out.push_str(&s[last..]);
    Some(out)
}

/// Float fields that also accept the strings "NaN"/"Infinity"/"-Infinity" and null.
mod lenient {
    use serde::de::{self, Deserializer, Visitor};
    use serde::Deserialize;
    use std::fmt;

    struct F(f64);

    impl<'de> Deserialize<'de> for F {
        fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
            d.deserialize_any(FVisitor)
        }
    }

    struct FVisitor;

    impl Visitor<'_> for FVisitor {
        type Value = F;
        fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
            f.write_str("a number")
        }
        fn visit_f64<E: de::Error>(self, v: f64) -> Result<F, E> {
            Ok(F(v))
        }
        fn visit_i64<E: de::Error>(self, v: i64) -> Result<F, E> {
            Ok(F(v as f64))
        }
        fn visit_u64<E: de::Error>(self, v: u64) -> Result<F, E> {
            Ok(F(v as f64))
        }
        fn visit_unit<E: de::Error>(self) -> Result<F, E> {
            Ok(F(f64::NAN))
        }
        fn visit_none<E: de::Error>(self) -> Result<F, E> {
            Ok(F(f64::NAN))
        }
        fn visit_str<E: de::Error>(self, v: &str) -> Result<F, E> {
            match v {
                "NaN" | "nan" => Ok(F(f64::NAN)),
                "Infinity" | "inf" => Ok(F(f64::INFINITY)),
                "-Infinity" | "-inf" => Ok(F(f64::NEG_INFINITY)),
                _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
            }
        }
    }

    pub fn one<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        F::deserialize(d).map(|f| f.0)
    }

    pub fn vec<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Vec::<F>::deserialize(d).map(|v| v.into_iter().map(|f| f.0).collect())
    }

    pub fn mat<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<Vec<f64>>, D::Error> {
        Vec::<Vec<F>>::deserialize(d).map(|m| {
            m.into_iter()
                .map(|r| r.into_iter().map(|f| f.0).collect())
                .collect()
        })
    }
}
