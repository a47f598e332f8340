//! The inverse model's labels in and out of `[f64]` samples with a [`LabelsHeader`].

use super::{now_ns, LabelsHeader, WireError};
use iceoryx2::port::publisher::Publisher;
use iceoryx2::service::Service;

/// Sends `actions` (`header.pairs` × `header.act_dim`) with `header` (`sent_ns` stamped now);
/// returns the number of subscribers reached.
pub fn send_labels<S: Service>(
    publisher: &Publisher<S, [f64], LabelsHeader>,
    header: LabelsHeader,
    actions: &[f64],
) -> Result<usize, WireError> {
    const SERVICE: &str = "labels";
    if header.pairs as usize * header.act_dim as usize != actions.len() {
        return Err(WireError::Unsendable {
            what: "labels",
            detail: format!(
                "{} values for {} pairs of {} actions",
                actions.len(),
                header.pairs,
                header.act_dim
            ),
        });
    }
    let mut sample = publisher
        .loan_slice_uninit(actions.len())
        .map_err(|e| WireError::transfer(SERVICE, "loan", e))?;
    *sample.user_header_mut() = LabelsHeader {
        sent_ns: now_ns(),
        ..header
    };
    let sample = sample.write_from_slice(actions);
    sample
        .send()
        .map_err(|e| WireError::transfer(SERVICE, "send", e))
}

/// Checks a received labels sample: the payload must be `pairs` × `act_dim` finite values.
pub fn read_labels(header: &LabelsHeader, payload: &[f64]) -> Result<Vec<f64>, WireError> {
    let expected = header.pairs as usize * header.act_dim as usize;
    if payload.len() != expected {
        return Err(WireError::corrupt(
            "labels",
            format!(
                "iteration {}: {} values for {} pairs of {} actions",
                header.iteration,
                payload.len(),
                header.pairs,
                header.act_dim
            ),
        ));
    }
    if let Some(i) = payload.iter().position(|x| !x.is_finite()) {
        return Err(WireError::corrupt(
            "labels",
            format!(
                "iteration {}: value {i} is {}",
                header.iteration, payload[i]
            ),
        ));
    }
    Ok(payload.to_vec())
}
