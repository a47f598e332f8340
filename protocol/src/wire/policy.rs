//! Policies in and out of `[f64]` samples with a [`PolicyHeader`].

use super::{now_ns, PolicyHeader, WireError, MAX_POLICY_LAYERS};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::Service;
use soil_nn::{Activation, GaussianPolicy, LayerJson, PolicyJson};
use std::mem::MaybeUninit;

/// [`PolicyHeader::activation`] of a tanh network (the policy of algorithms §1.1).
pub const ACTIVATION_TANH: u32 = 0;
/// [`PolicyHeader::activation`] of a relu network.
pub const ACTIVATION_RELU: u32 = 1;

/// Payload length in f64 of `policy`: θ, then the four transforms.
pub fn policy_payload_len(policy: &GaussianPolicy) -> usize {
    policy.num_params() + 2 * policy.obs_dim() + 2 * policy.act_dim()
}

fn unsendable(detail: String) -> WireError {
    WireError::Unsendable {
        what: "policy",
        detail,
    }
}

/// The header of `policy` as version `version` (`sent_ns` is stamped now).
pub fn policy_header(policy: &GaussianPolicy, version: u32) -> Result<PolicyHeader, WireError> {
    let sizes = policy.layer_sizes();
    if sizes.len() > MAX_POLICY_LAYERS {
        return Err(unsendable(format!(
            "{} layers (sizes {sizes:?}); the wire carries at most {MAX_POLICY_LAYERS}",
            sizes.len()
        )));
    }
    let mut layer_sizes = [0u32; MAX_POLICY_LAYERS];
    for (dst, &s) in layer_sizes.iter_mut().zip(sizes) {
        *dst = u32::try_from(s).map_err(|_| unsendable(format!("layer size {s} exceeds u32")))?;
    }
    let n_params = u32::try_from(policy.num_params())
        .map_err(|_| unsendable(format!("{} parameters", policy.num_params())))?;
    let activation = match policy.layout().activation() {
        Activation::Tanh => ACTIVATION_TANH,
        Activation::Relu => ACTIVATION_RELU,
    };
    Ok(PolicyHeader {
        min_log_std: policy.min_log_std(),
        sent_ns: now_ns(),
        version,
        n_layers: sizes.len() as u32,
        layer_sizes,
        n_params,
        activation,
    })
}

/// Writes `policy` straight into a loaned sample of exactly [`policy_payload_len`] elements and
/// its header; the sample is ready to send.
pub fn write_policy<S: Service>(
    mut sample: SampleMutUninit<S, [MaybeUninit<f64>], PolicyHeader>,
    policy: &GaussianPolicy,
    version: u32,
) -> Result<SampleMut<S, [f64], PolicyHeader>, WireError> {
    let header = policy_header(policy, version)?;
    let payload = sample.payload_mut();
    if payload.len() != policy_payload_len(policy) {
        return Err(unsendable(format!(
            "the loaned sample holds {} values, the policy needs {}",
            payload.len(),
            policy_payload_len(policy)
        )));
    }
    let parts = [
        policy.params(),
        policy.in_shift(),
        policy.in_scale(),
        policy.out_shift(),
        policy.out_scale(),
    ];
    let mut dst = payload.iter_mut();
    for src in parts {
        // `src` first: zip stops on it without taking one more element of `dst`.
        for (&s, d) in src.iter().zip(dst.by_ref()) {
            d.write(s);
        }
    }
    *sample.user_header_mut() = header;
    // SAFETY: the five parts add up to the payload length (checked above), all written.
    Ok(unsafe { sample.assume_init() })
}

/// Loans, writes and sends `policy` as version `version`; returns the number of subscribers
/// it reached (it also stays in the service's history for late subscribers).
pub fn send_policy<S: Service>(
    publisher: &Publisher<S, [f64], PolicyHeader>,
    policy: &GaussianPolicy,
    version: u32,
) -> Result<usize, WireError> {
    const SERVICE: &str = "policy";
    let sample = publisher
        .loan_slice_uninit(policy_payload_len(policy))
        .map_err(|e| WireError::transfer(SERVICE, "loan", e))?;
    let sample = write_policy(sample, policy, version)?;
    sample
        .send()
        .map_err(|e| WireError::transfer(SERVICE, "send", e))
}

fn corrupt(detail: String) -> WireError {
    WireError::corrupt("policy", detail)
}

/// Rebuilds the policy of a received sample (`sample.user_header()`, `sample.payload()`):
/// sizes are checked against each other and every number must be finite. The version is
/// `header.version`.
pub fn read_policy(header: &PolicyHeader, payload: &[f64]) -> Result<GaussianPolicy, WireError> {
    let h = header;
    let v = h.version;
    let n_layers = h.n_layers as usize;
    if !(2..=MAX_POLICY_LAYERS).contains(&n_layers) {
        return Err(corrupt(format!(
            "version {v}: {n_layers} layers (2 to {MAX_POLICY_LAYERS} expected)"
        )));
    }
    let sizes: Vec<usize> = h.layer_sizes[..n_layers]
        .iter()
        .map(|&s| s as usize)
        .collect();
    if sizes.contains(&0) || h.layer_sizes[n_layers..].iter().any(|&s| s != 0) {
        return Err(corrupt(format!(
            "version {v}: layer sizes {:?} with n_layers {n_layers}",
            h.layer_sizes
        )));
    }
    let (n, m) = (sizes[0], sizes[n_layers - 1]);
    // In u128: at most 7 products of sizes below 2^32 cannot overflow it, whatever a corrupt
    // header says.
    let net128: u128 = sizes
        .windows(2)
        .map(|w| w[0] as u128 * w[1] as u128 + w[1] as u128)
        .sum();
    if h.n_params as u128 != net128 + m as u128 {
        return Err(corrupt(format!(
            "version {v}: n_params {} but layer sizes {sizes:?} need {}",
            h.n_params,
            net128 + m as u128
        )));
    }
    // n_params fits u32, so from here on the sizes are small.
    let net = net128 as usize;
    let expected = net + m + 2 * n + 2 * m;
    if payload.len() != expected {
        return Err(corrupt(format!(
            "version {v}: {} values for layer sizes {sizes:?} (expected {expected})",
            payload.len()
        )));
    }
    if let Some(i) = payload.iter().position(|x| !x.is_finite()) {
        return Err(corrupt(format!(
            "version {v}: value {i} of {} is {}",
            payload.len(),
            payload[i]
        )));
    }
    let nonlinearity = match h.activation {
        ACTIVATION_TANH => Activation::Tanh,
        ACTIVATION_RELU => Activation::Relu,
        a => return Err(corrupt(format!("version {v}: activation code {a}"))),
    };
    let (theta, rest) = payload.split_at(net + m);
    let (in_shift, rest) = rest.split_at(n);
    let (in_scale, rest) = rest.split_at(n);
    let (out_shift, out_scale) = rest.split_at(m);
    let (net_params, log_std) = theta.split_at(net);
    let mut layers = Vec::with_capacity(n_layers - 1);
    let mut at = 0;
    for w in sizes.windows(2) {
        let (n_in, n_out) = (w[0], w[1]);
        let weight = &net_params[at..at + n_in * n_out];
        at += n_in * n_out;
        let bias = &net_params[at..at + n_out];
        at += n_out;
        layers.push((weight.to_vec(), bias.to_vec()));
    }
    let bad = |e: soil_nn::PolicyError| corrupt(format!("version {v}: {e}"));
    let policy = match nonlinearity {
        Activation::Tanh => GaussianPolicy::from_parts(
            &sizes,
            layers,
            log_std.to_vec(),
            h.min_log_std,
            in_shift.to_vec(),
            in_scale.to_vec(),
            out_shift.to_vec(),
            out_scale.to_vec(),
        )
        .map_err(bad)?,
        Activation::Relu => GaussianPolicy::from_json(&PolicyJson {
            task: String::new(),
            obs_dim: n,
            act_dim: m,
            layer_sizes: sizes.clone(),
            nonlinearity: nonlinearity.name().to_string(),
            layers: layers
                .into_iter()
                .map(|(w, b)| LayerJson {
                    weight: w.chunks(w.len() / b.len()).map(<[f64]>::to_vec).collect(),
                    bias: b,
                })
                .collect(),
            log_std: log_std.to_vec(),
            min_log_std: h.min_log_std,
            in_shift: in_shift.to_vec(),
            in_scale: in_scale.to_vec(),
            out_shift: out_shift.to_vec(),
            out_scale: out_scale.to_vec(),
        })
        .map_err(bad)?,
    };
    // θ is copied as it is: the log-stds a learner sends are already clamped, and clamping
    // here again would hide a learner that sends values below its own floor.
    if policy.params() != theta {
        return Err(corrupt(format!(
            "version {v}: log_std below min_log_std {}",
            h.min_log_std
        )));
    }
    Ok(policy)
}
