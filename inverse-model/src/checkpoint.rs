//! Checkpoint of an [`InverseTrainer`]: everything that determines its future (config, buffer,
//! member parameters, Adam states, normalizer, RNG states, counters), so that a restored trainer
//! continues bit for bit.
//!
//! Layout (little-endian):
//!
//! | bytes | content |
//! |---|---|
//! | 8 | magic `SOILINV\0` |
//! | 4 | format version (u32) |
//! | 8 | header length H (u64) |
//! | H | postcard [`Header`]: everything but the buffer's data |
//! | … | buffer data, raw f32: per trajectory segment its (T+1)·n observations, then its T·m actions |
//! | 8 | checksum (u64, xxh64-style) of all preceding bytes |
//!
//! The buffer (up to hundreds of MB) is written as raw f32 bytes, not through serde. Decoding
//! verifies the checksum first, then every size and invariant before allocating anything.

use crate::buffer::{ReplayBuffer, Segment};
use crate::config::InverseConfig;
use crate::model::{InverseModel, Normalizer};
use crate::trainer::{InverseTrainer, Scratch};
use crate::InverseError;
use rand_pcg::Pcg64;
use serde::{Deserialize, Serialize};
use soil_nn::{Adam, Mlp};
use std::collections::VecDeque;
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

/// File magic.
pub const MAGIC: &[u8; 8] = b"SOILINV\0";
/// Current format version: 3 adds the normalizer's clamp bounds; 2 stored the config as JSON
/// (so that new keys with defaults do not change the layout); 1 as postcard fields. 1 and 2
/// are still read.
pub const FORMAT_VERSION: u32 = 3;

const PREFIX: usize = 8 + 4 + 8;

/// The config inside a format-2 header: JSON text (self-describing, unlike postcard).
struct CfgJson(InverseConfig);

impl Serialize for CfgJson {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        let text = serde_json::to_string(&self.0).map_err(serde::ser::Error::custom)?;
        s.serialize_str(&text)
    }
}

impl<'de> Deserialize<'de> for CfgJson {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        let text = String::deserialize(d)?;
        serde_json::from_str(&text)
            .map(CfgJson)
            .map_err(serde::de::Error::custom)
    }
}

/// [`InverseConfig`] as format 1 encoded it (its fields before the input-standardisation keys).
#[derive(Serialize, Deserialize)]
struct ConfigV1 {
    hidden_sizes: Vec<usize>,
    activation: soil_nn::Activation,
    input: crate::InputEncoding,
    std_floor: f64,
    target: crate::TargetMode,
    lr: f64,
    batch_size: usize,
    n_inv: usize,
    buffer: crate::BufferKind,
    buffer_capacity: usize,
    ensemble: usize,
    label_clip: bool,
    grad_shards: usize,
}

impl From<ConfigV1> for InverseConfig {
    fn from(c: ConfigV1) -> Self {
        InverseConfig {
            hidden_sizes: c.hidden_sizes,
            activation: c.activation,
            input: c.input,
            std_floor: c.std_floor,
            target: c.target,
            lr: c.lr,
            batch_size: c.batch_size,
            n_inv: c.n_inv,
            buffer: c.buffer,
            buffer_capacity: c.buffer_capacity,
            ensemble: c.ensemble,
            label_clip: c.label_clip,
            grad_shards: c.grad_shards,
            ..InverseConfig::default()
        }
    }
}

type Header = HeaderOf<CfgJson, Bounds>;

/// The normalizer's clamp bounds (format 3; formats 1 and 2 had none: `()`, zero bytes).
#[derive(Serialize, Deserialize)]
struct Bounds {
    lo: Vec<f64>,
    hi: Vec<f64>,
}

#[derive(Serialize, Deserialize)]
struct HeaderOf<C, B> {
    cfg: C,
    seed: u64,
    obs_dim: u64,
    act_dim: u64,
    iterations: u64,
    train_steps: u64,
    norm_mean: Vec<f64>,
    norm_std: Vec<f64>,
    /// Flat parameters per member (sizes follow from cfg and the dims).
    params: Vec<Vec<f64>>,
    opts: Vec<Adam>,
    rngs: Vec<Pcg64>,
    head: u64,
    tail: u64,
    /// (first global id, steps) per segment.
    segments: Vec<(u64, u64)>,
    bounds: B,
}

impl<C, B> HeaderOf<C, B> {
    fn map_cfg<D, E>(self, f: impl FnOnce(C) -> D, g: impl FnOnce(B) -> E) -> HeaderOf<D, E> {
        HeaderOf {
            cfg: f(self.cfg),
            seed: self.seed,
            obs_dim: self.obs_dim,
            act_dim: self.act_dim,
            iterations: self.iterations,
            train_steps: self.train_steps,
            norm_mean: self.norm_mean,
            norm_std: self.norm_std,
            params: self.params,
            opts: self.opts,
            rngs: self.rngs,
            head: self.head,
            tail: self.tail,
            segments: self.segments,
            bounds: g(self.bounds),
        }
    }
}

/// Streaming xxh64-style hash (4 lanes of 8-byte words); a corruption check, not cryptographic.
struct Hasher {
    lanes: [u64; 4],
    buf: [u8; 32],
    buf_len: usize,
    total: u64,
}

const P1: u64 = 0x9E37_79B1_85EB_CA87;
const P2: u64 = 0xC2B2_AE3D_27D4_EB4F;
const P3: u64 = 0x1656_67B1_9E37_79F9;

#[inline]
fn round(acc: u64, w: u64) -> u64 {
    acc.wrapping_add(w.wrapping_mul(P2))
        .rotate_left(31)
        .wrapping_mul(P1)
}

impl Hasher {
    fn new() -> Self {
        Self {
            lanes: [P1.wrapping_add(P2), P2, 0, 0u64.wrapping_sub(P1)],
            buf: [0; 32],
            buf_len: 0,
            total: 0,
        }
    }

    #[inline]
    fn block(&mut self, b: &[u8]) {
        for (lane, w) in self.lanes.iter_mut().zip(b.chunks_exact(8)) {
            *lane = round(*lane, u64::from_le_bytes(w.try_into().unwrap()));
        }
    }

    fn update(&mut self, mut data: &[u8]) {
        self.total += data.len() as u64;
        if self.buf_len > 0 {
            let take = (32 - self.buf_len).min(data.len());
            self.buf[self.buf_len..self.buf_len + take].copy_from_slice(&data[..take]);
            self.buf_len += take;
            data = &data[take..];
            if self.buf_len < 32 {
                return;
            }
            let b = self.buf;
            self.block(&b);
            self.buf_len = 0;
        }
        let mut blocks = data.chunks_exact(32);
        for b in &mut blocks {
            self.block(b);
        }
        let rest = blocks.remainder();
        self.buf[..rest.len()].copy_from_slice(rest);
        self.buf_len = rest.len();
    }

    fn finish(&self) -> u64 {
        let [a, b, c, d] = self.lanes;
        let mut h = a
            .rotate_left(1)
            .wrapping_add(b.rotate_left(7))
            .wrapping_add(c.rotate_left(12))
            .wrapping_add(d.rotate_left(18));
        for l in self.lanes {
            h = (h ^ round(0, l)).wrapping_mul(P1).wrapping_add(P3);
        }
        h = h.wrapping_add(self.total);
        for &byte in &self.buf[..self.buf_len] {
            h = (h ^ (byte as u64).wrapping_mul(P3))
                .rotate_left(11)
                .wrapping_mul(P1);
        }
        h ^= h >> 33;
        h = h.wrapping_mul(P2);
        h ^= h >> 29;
        h = h.wrapping_mul(P3);
        h ^ (h >> 32)
    }
}

/// The checksum that ends a checkpoint, over all bytes before it (public for tools that build
/// checkpoints byte by byte, such as the fuzz targets, which re-seal what they mutate).
pub fn checksum(bytes: &[u8]) -> u64 {
    let mut h = Hasher::new();
    h.update(bytes);
    h.finish()
}

/// Writes through to `inner` and hashes what it writes.
struct HashWriter<'w, W: Write> {
    inner: &'w mut W,
    hash: Hasher,
}

impl<W: Write> HashWriter<'_, W> {
    fn put(&mut self, b: &[u8]) -> std::io::Result<()> {
        self.hash.update(b);
        self.inner.write_all(b)
    }

    fn put_f32s(&mut self, xs: &[f32], tmp: &mut Vec<u8>) -> std::io::Result<()> {
        for chunk in xs.chunks(16 * 1024) {
            tmp.clear();
            for x in chunk {
                tmp.extend_from_slice(&x.to_le_bytes());
            }
            self.put(tmp)?;
        }
        Ok(())
    }
}

fn corrupt(msg: impl Into<String>) -> InverseError {
    InverseError::Checkpoint(msg.into())
}

impl InverseTrainer {
    fn header(&self) -> Header {
        let b = &self.buffer;
        Header {
            cfg: CfgJson(self.cfg.clone()),
            seed: self.seed,
            obs_dim: self.obs_dim() as u64,
            act_dim: self.act_dim() as u64,
            iterations: self.iterations,
            train_steps: self.train_steps,
            norm_mean: self.model.normalizer.mean().to_vec(),
            norm_std: self.model.normalizer.std().to_vec(),
            params: self
                .model
                .members
                .iter()
                .map(|m| m.params().to_vec())
                .collect(),
            opts: self.opts.clone(),
            rngs: self.rngs.clone(),
            head: b.head,
            tail: b.tail,
            segments: b.segs.iter().map(|s| (s.first, s.steps as u64)).collect(),
            bounds: Bounds {
                lo: self.model.normalizer.lo().to_vec(),
                hi: self.model.normalizer.hi().to_vec(),
            },
        }
    }

    /// Size in bytes of [`InverseTrainer::to_bytes`]'s output.
    pub fn checkpoint_len(&self) -> usize {
        let h = postcard::to_allocvec(&self.header())
            .expect("postcard encoding of plain data cannot fail");
        let data: usize = self
            .buffer
            .segs
            .iter()
            .map(|s| (s.obs.len() + s.act.len()) * 4)
            .sum();
        PREFIX + h.len() + data + 8
    }

    /// Streams the checkpoint into `w` (see the module docs for the layout).
    pub fn write_to<W: Write>(&self, w: &mut W) -> std::io::Result<()> {
        let header = postcard::to_allocvec(&self.header())
            .expect("postcard encoding of plain data cannot fail");
        let mut hw = HashWriter {
            inner: w,
            hash: Hasher::new(),
        };
        hw.put(MAGIC)?;
        hw.put(&FORMAT_VERSION.to_le_bytes())?;
        hw.put(&(header.len() as u64).to_le_bytes())?;
        hw.put(&header)?;
        let mut tmp = Vec::with_capacity(64 * 1024);
        for s in &self.buffer.segs {
            hw.put_f32s(&s.obs, &mut tmp)?;
            hw.put_f32s(&s.act, &mut tmp)?;
        }
        let sum = hw.hash.finish();
        hw.inner.write_all(&sum.to_le_bytes())
    }

    /// The checkpoint as bytes.
    pub fn to_bytes(&self) -> Vec<u8> {
        let mut out = Vec::with_capacity(self.checkpoint_len());
        self.write_to(&mut out)
            .expect("writing to a Vec cannot fail");
        out
    }

    /// Restores a trainer from [`InverseTrainer::to_bytes`]'s output. Never panics: garbage,
    /// truncation, a wrong version or inconsistent contents give [`InverseError::Checkpoint`].
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, InverseError> {
        Self::read_from(
            &mut std::io::Cursor::new(bytes),
            bytes.len() as u64,
            "<memory>",
        )
    }

    /// Restores a trainer from the `len` bytes at `r`'s position, in two passes (the checksum
    /// first, then the decoding) so that no copy of the file is held: a resumed trainer's
    /// memory is its buffer, not its buffer twice. `name` names the source in I/O errors.
    pub fn read_from<R: Read + Seek>(
        r: &mut R,
        len: u64,
        name: &str,
    ) -> Result<Self, InverseError> {
        let io = |source| InverseError::Io {
            path: name.to_string(),
            source,
        };
        if len < (PREFIX + 8) as u64 {
            return Err(corrupt(format!(
                "{len} bytes is too short for a checkpoint"
            )));
        }
        let start = r.stream_position().map_err(io)?;
        let mut prefix = [0u8; PREFIX];
        r.read_exact(&mut prefix).map_err(io)?;
        if &prefix[..8] != MAGIC {
            return Err(corrupt(
                "not an inverse-model checkpoint (no SOILINV magic)",
            ));
        }
        let version = u32::from_le_bytes(prefix[8..12].try_into().unwrap());
        if !(1..=FORMAT_VERSION).contains(&version) {
            return Err(corrupt(format!(
                "format version {version}, this build reads versions 1 to {FORMAT_VERSION}"
            )));
        }
        // Pass 1: the checksum over everything before it.
        let mut hash = Hasher::new();
        hash.update(&prefix);
        let mut chunk = vec![0u8; len.min(1 << 20) as usize]; // ≥ PREFIX + 8 bytes
        let mut left = len - 8 - PREFIX as u64;
        while left > 0 {
            let c = &mut chunk[..left.min(1 << 20) as usize];
            r.read_exact(c).map_err(io)?;
            hash.update(c);
            left -= c.len() as u64;
        }
        let mut sum = [0u8; 8];
        r.read_exact(&mut sum).map_err(io)?;
        if hash.finish() != u64::from_le_bytes(sum) {
            return Err(corrupt("checksum mismatch (truncated or damaged)"));
        }
        // Pass 2: decode what was verified.
        r.seek(SeekFrom::Start(start + PREFIX as u64)).map_err(io)?;
        let hlen = u64::from_le_bytes(prefix[12..20].try_into().unwrap());
        decode(r, version, hlen, len - 8 - PREFIX as u64, &mut chunk).map_err(|e| match e {
            Decode::Io(source) => io(source),
            Decode::Bad(e) => e,
        })
    }

    /// Writes the checkpoint to `path` atomically (temporary sibling, fsync, rename).
    pub fn save(&self, path: &Path) -> Result<(), InverseError> {
        let io = |source| InverseError::Io {
            path: path.display().to_string(),
            source,
        };
        let dir = path
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        std::fs::create_dir_all(dir).map_err(io)?;
        let name = path
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let tmp = dir.join(format!(".{name}.tmp{}", std::process::id()));
        let result = (|| {
            let f = std::fs::File::create(&tmp)?;
            let mut w = std::io::BufWriter::with_capacity(1 << 20, f);
            self.write_to(&mut w)?;
            let f = w.into_inner().map_err(|e| e.into_error())?;
            f.sync_all()?;
            std::fs::rename(&tmp, path)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result.map_err(io)
    }

    /// Reads a checkpoint written by [`InverseTrainer::save`].
    pub fn load(path: &Path) -> Result<Self, InverseError> {
        let name = path.display().to_string();
        let io = |source| InverseError::Io {
            path: name.clone(),
            source,
        };
        let mut f = std::fs::File::open(path).map_err(io)?;
        let len = f.metadata().map_err(io)?.len();
        Self::read_from(&mut f, len, &name).map_err(|e| match e {
            InverseError::Checkpoint(m) => InverseError::Checkpoint(format!("{name}: {m}")),
            e => e,
        })
    }
}

/// A decoding failure: the reader's, or the contents'.
enum Decode {
    Io(std::io::Error),
    Bad(InverseError),
}

impl From<InverseError> for Decode {
    fn from(e: InverseError) -> Self {
        Decode::Bad(e)
    }
}

/// Decodes the checkpoint whose `rest` bytes after the prefix (header and buffer data, no
/// checksum) `r` is positioned at; magic, version and checksum are already checked. `chunk`
/// is scratch for the buffer data, read a chunk at a time straight into the segments.
fn decode<R: Read>(
    r: &mut R,
    version: u32,
    hlen: u64,
    rest: u64,
    chunk: &mut [u8],
) -> Result<InverseTrainer, Decode> {
    if hlen > rest {
        return Err(corrupt(format!(
            "header length {hlen} exceeds the {rest} bytes left"
        ))
        .into());
    }
    let mut hbytes = vec![0u8; hlen as usize];
    r.read_exact(&mut hbytes).map_err(Decode::Io)?;
    let hbytes = &hbytes[..];
    let data_len = rest - hlen;
    let (h, extra): (HeaderOf<InverseConfig, Option<Bounds>>, _) = if version == 1 {
        let (h, extra): (HeaderOf<ConfigV1, ()>, _) =
            postcard::take_from_bytes(hbytes).map_err(|e| corrupt(format!("header: {e}")))?;
        (h.map_cfg(InverseConfig::from, |()| None), extra)
    } else if version == 2 {
        let (h, extra): (HeaderOf<CfgJson, ()>, _) =
            postcard::take_from_bytes(hbytes).map_err(|e| corrupt(format!("header: {e}")))?;
        (h.map_cfg(|c| c.0, |()| None), extra)
    } else {
        let (h, extra): (Header, _) =
            postcard::take_from_bytes(hbytes).map_err(|e| corrupt(format!("header: {e}")))?;
        (h.map_cfg(|c| c.0, Some), extra)
    };
    if !extra.is_empty() {
        return Err(corrupt(format!("{} stray bytes after the header", extra.len())).into());
    }
    h.cfg.validate().map_err(|e| corrupt(e.to_string()))?;
    let (n, m) = (
        usize::try_from(h.obs_dim).ok(),
        usize::try_from(h.act_dim).ok(),
    );
    let (Some(n), Some(m)) = (n, m) else {
        return Err(corrupt("dimensions do not fit in usize").into());
    };
    if n == 0 || m == 0 || n > 1 << 20 || m > 1 << 20 {
        return Err(corrupt(format!("implausible dimensions {n}/{m}")).into());
    }
    let k = h.cfg.ensemble;
    if h.params.len() != k || h.opts.len() != k || h.rngs.len() != k {
        return Err(corrupt(format!(
            "ensemble of {k} but {} parameter vectors, {} optimizers, {} RNGs",
            h.params.len(),
            h.opts.len(),
            h.rngs.len()
        ))
        .into());
    }
    let mut normalizer = Normalizer::new(h.norm_mean, h.norm_std)
        .map_err(|e| corrupt(format!("normalizer: {e}")))?;
    if let Some(b) = h.bounds {
        normalizer = normalizer
            .with_bounds(b.lo, b.hi)
            .map_err(|e| corrupt(format!("normalizer: {e}")))?;
    }
    if normalizer.dim() != n {
        return Err(corrupt(format!(
            "normalizer has {} dims, states {n}",
            normalizer.dim()
        ))
        .into());
    }
    let sizes = h.cfg.layer_sizes(n, m);
    let mut members = Vec::with_capacity(k);
    for p in h.params {
        let net = Mlp::from_params(&sizes, h.cfg.activation, p)
            .map_err(|e| corrupt(format!("member: {e}")))?;
        members.push(net);
    }
    for (net, opt) in members.iter().zip(&h.opts) {
        if opt.first_moment().len() != net.num_params()
            || opt.second_moment().len() != net.num_params()
        {
            return Err(corrupt("optimizer state does not match the network size").into());
        }
    }

    // Buffer metadata, then the data, whose size is checked before anything is allocated.
    let (head, tail) = (h.head, h.tail);
    if head > tail {
        return Err(corrupt(format!("buffer head {head} after tail {tail}")).into());
    }
    let mut need: u64 = 0;
    let mut expect_first = None;
    for &(first, steps) in &h.segments {
        if steps == 0 {
            return Err(corrupt("empty trajectory segment").into());
        }
        if let Some(e) = expect_first {
            if first != e {
                return Err(corrupt("buffer segments are not contiguous").into());
            }
        }
        let end = first
            .checked_add(steps)
            .ok_or_else(|| corrupt("segment id overflow"))?;
        expect_first = Some(end);
        let vals = steps
            .checked_add(1)
            .and_then(|s1| s1.checked_mul(n as u64))
            .and_then(|o| steps.checked_mul(m as u64).and_then(|a| o.checked_add(a)))
            .ok_or_else(|| corrupt("segment size overflow"))?;
        need = vals
            .checked_mul(4)
            .and_then(|b| need.checked_add(b))
            .ok_or_else(|| corrupt("buffer size overflow"))?;
    }
    let consistent = match (h.segments.first(), expect_first) {
        (Some(&(first, steps)), Some(end)) => head >= first && head < first + steps && end == tail,
        _ => head == tail,
    };
    if !consistent {
        return Err(corrupt("buffer head/tail do not match its segments").into());
    }
    if h.cfg.buffer == crate::BufferKind::Fifo && tail - head > h.cfg.buffer_capacity as u64 {
        return Err(corrupt("buffer holds more transitions than its capacity").into());
    }
    if need != data_len {
        return Err(corrupt(format!(
            "buffer data is {data_len} bytes, the segments need {need}"
        ))
        .into());
    }
    let mut segs = VecDeque::with_capacity(h.segments.len());
    let per_chunk = chunk.len() / 4;
    let mut take = |len: usize| -> Result<Box<[f32]>, Decode> {
        let mut v = vec![0.0f32; len].into_boxed_slice();
        for part in v.chunks_mut(per_chunk) {
            let bytes = &mut chunk[..4 * part.len()];
            r.read_exact(bytes).map_err(Decode::Io)?;
            for (d, c) in part.iter_mut().zip(bytes.chunks_exact(4)) {
                *d = f32::from_le_bytes([c[0], c[1], c[2], c[3]]);
            }
        }
        Ok(v)
    };
    for &(first, steps) in &h.segments {
        let steps = steps as usize;
        let obs = take((steps + 1) * n)?;
        let act = take(steps * m)?;
        segs.push_back(Segment {
            first,
            steps,
            obs,
            act,
        });
    }
    let buffer = ReplayBuffer {
        kind: h.cfg.buffer,
        capacity: h.cfg.buffer_capacity,
        obs_dim: n,
        act_dim: m,
        segs,
        head,
        tail,
    };
    let model = InverseModel {
        obs_dim: n,
        act_dim: m,
        encoding: h.cfg.input,
        dims: h.cfg.selected_dims(n).map_err(|e| corrupt(e.to_string()))?,
        input_clip: h.cfg.input_clip,
        members,
        normalizer,
    };
    Ok(InverseTrainer {
        cfg: h.cfg,
        seed: h.seed,
        buffer,
        model,
        opts: h.opts,
        rngs: h.rngs,
        iterations: h.iterations,
        train_steps: h.train_steps,
        scratch: Scratch::default(),
        stream: None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A small trainer: a 4-unit model of 3-dim states and 2-dim actions.
    fn small_trainer() -> InverseTrainer {
        let cfg = InverseConfig {
            hidden_sizes: vec![4],
            n_inv: 1,
            batch_size: 2,
            ..Default::default()
        };
        InverseTrainer::new(cfg, 3, 2, 5).unwrap()
    }

    /// Rewrites the trailing checksum over the (altered) body.
    fn reseal(b: &mut [u8]) {
        let n = b.len();
        let sum = checksum(&b[..n - 8]);
        b[n - 8..].copy_from_slice(&sum.to_le_bytes());
    }

    /// A checkpoint whose checksum is valid but whose header is altered must still be refused
    /// (or accepted only if consistent), never panic.
    #[test]
    fn consistent_checksum_with_bad_contents_is_an_error() {
        let bytes = small_trainer().to_bytes();
        let hlen = u64::from_le_bytes(bytes[12..20].try_into().unwrap()) as usize;
        for i in PREFIX..PREFIX + hlen {
            for flip in [1u8, 0x80, 0xff] {
                let mut b = bytes.clone();
                b[i] ^= flip;
                reseal(&mut b);
                let _ = InverseTrainer::from_bytes(&b);
            }
        }
        // A wrong header length with a valid checksum.
        let mut b = bytes.clone();
        b[12..20].copy_from_slice(&(u64::MAX).to_le_bytes());
        reseal(&mut b);
        assert!(InverseTrainer::from_bytes(&b).is_err());
    }

    /// Format 2 keeps every config key (the new input-standardisation keys included); a
    /// format-1 checkpoint (postcard config fields, written before those keys) is still read,
    /// with the keys at their defaults.
    #[test]
    fn new_config_keys_round_trip_and_format_1_is_still_read() {
        let cfg = InverseConfig {
            hidden_sizes: vec![4],
            n_inv: 1,
            batch_size: 2,
            norm_stats: crate::NormStats::BufferAndDemos,
            input_clip: 5.0,
            state_dims: "0-1".into(),
            ..Default::default()
        };
        let tr = InverseTrainer::new(cfg.clone(), 3, 2, 5).unwrap();
        let back = InverseTrainer::from_bytes(&tr.to_bytes()).unwrap();
        assert_eq!(back.config(), &cfg);
        assert_eq!(back.to_bytes(), tr.to_bytes());

        // The same trainer at the old keys' defaults, as format 1 wrote it.
        let old = small_trainer();
        let h = old.header();
        let c = h.cfg.0.clone();
        let v1 = h.map_cfg(
            |_| ConfigV1 {
                hidden_sizes: c.hidden_sizes.clone(),
                activation: c.activation,
                input: c.input,
                std_floor: c.std_floor,
                target: c.target,
                lr: c.lr,
                batch_size: c.batch_size,
                n_inv: c.n_inv,
                buffer: c.buffer,
                buffer_capacity: c.buffer_capacity,
                ensemble: c.ensemble,
                label_clip: c.label_clip,
                grad_shards: c.grad_shards,
            },
            |_| (),
        );
        let header = postcard::to_allocvec(&v1).unwrap();
        let mut b = MAGIC.to_vec();
        b.extend(1u32.to_le_bytes());
        b.extend((header.len() as u64).to_le_bytes());
        b.extend(&header);
        let sum = checksum(&b);
        b.extend(sum.to_le_bytes());
        let read = InverseTrainer::from_bytes(&b).unwrap();
        assert_eq!(read.to_bytes(), old.to_bytes());
    }

    /// One state has several spellings the decoder accepts (the config's JSON text: `1e-03` for
    /// `0.001`; formats 1 and 2), and the writer picks one: what a restored trainer writes is
    /// canonical, a fixed point of reading and writing, not the input's bytes. (The fuzz
    /// target asserted the input's bytes and failed on such a spelling.)
    #[test]
    fn another_spelling_of_the_config_reads_and_writes_back_canonical() {
        let tr = small_trainer();
        let canonical = tr.to_bytes();
        let key = b"\"lr\":0.001";
        let at = canonical
            .windows(key.len())
            .position(|w| w == key)
            .expect("the header spells lr as JSON");
        let mut b = canonical.clone();
        b[at + 5..at + 10].copy_from_slice(b"1e-03"); // the same number
        reseal(&mut b);
        let read = InverseTrainer::from_bytes(&b).unwrap();
        assert_eq!(read.config(), tr.config());
        let out = read.to_bytes();
        assert_ne!(out, b);
        assert_eq!(out, canonical);
        assert_eq!(InverseTrainer::from_bytes(&out).unwrap().to_bytes(), out);
    }

    #[test]
    fn hasher_streaming_matches_one_shot() {
        let data: Vec<u8> = (0..1000u32).map(|i| (i * 7 + 3) as u8).collect();
        let one = checksum(&data);
        for split in [0, 1, 7, 31, 32, 33, 500, 999, 1000] {
            let mut h = Hasher::new();
            h.update(&data[..split]);
            h.update(&data[split..]);
            assert_eq!(h.finish(), one, "split {split}");
        }
        let mut d2 = data.clone();
        d2[500] ^= 1;
        assert_ne!(checksum(&d2), one);
    }
}
