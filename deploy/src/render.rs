//! `soil render`: rollouts (or a demonstration played back) drawn headless by MuJoCo's own
//! renderer (`soil_mujoco::render`), written as PNG frames, an animated GIF, or MP4 through
//! `ffmpeg`. The episode drawn is the very one `soil eval` scores: the same work items, the
//! same seeds, through [`rollout_watched`].

use anyhow::{bail, Context, Result};
use soil_actor::rollout::{rollout_watched, Scratch};
use soil_actor::{Env, EnvSpec, EnvVariant, TaskId};
use soil_mujoco::render::{Camera, Image, Renderer};
use soil_nn::GaussianPolicy;
use soil_protocol::demos::DemoSet;
use soil_protocol::Mode;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// Environment steps per second of simulated time (frame skip 5 × 2 ms).
pub const STEPS_PER_SECOND: f64 = 100.0;

/// The default view: in front of the hand and to its side, so the fingers are not hidden
/// behind the arm (the models' own cameras look from behind it); door's from further away.
pub fn free_camera(task: TaskId) -> Camera {
    let (lookat, distance, azimuth) = match task {
        TaskId::Door => ([-0.05, 0.05, 0.25], 1.5, 135.0),
        // from the target's side, facing the palm: the hand and the object fill the picture
        TaskId::Relocate => ([0.0, 0.0, 0.12], 0.75, -60.0),
        // close to the palm: the pen is small
        TaskId::Pen => ([0.0, -0.2, 0.22], 0.45, 135.0),
        _ => ([0.0, -0.1, 0.2], 0.9, 135.0),
    };
    Camera::Free {
        lookat,
        distance,
        azimuth,
        elevation: -25.0,
    }
}

/// What is drawn.
pub enum Source<'a> {
    /// Episodes of a policy's mean action (or samples), seeded as `soil eval` seeds them.
    Policy {
        policy: &'a GaussianPolicy,
        episodes: usize,
        seed: u64,
        mode: Mode,
    },
    /// One demonstration, from its recorded initial state by its recorded actions.
    Demo { set: &'a DemoSet, episode: usize },
}

pub struct RenderArgs<'a> {
    pub task: TaskId,
    pub source: Source<'a>,
    pub assets: &'a Path,
    pub variant: &'a EnvVariant,
    pub camera: Camera,
    pub width: u32,
    pub height: u32,
    /// Frames per second of the output; every round(100 / fps)-th step is drawn.
    pub fps: f64,
    /// `None` writes to memory ([`frames`]).
    pub out: Option<&'a Path>,
    /// With `out = X.png`: that many frames, evenly spaced, side by side.
    pub strip: Option<usize>,
    pub show_progress: bool,
}

#[derive(Debug, serde::Serialize)]
pub struct RenderReport {
    pub out: String,
    pub format: &'static str,
    pub frames: usize,
    pub width: u32,
    pub height: u32,
    pub fps: f64,
    /// Frames drawn per second of wall time (rendering and encoding, not simulation).
    pub render_fps: f64,
    /// Each episode's return and whether it succeeded (the task's criterion).
    pub episodes: Vec<(f64, bool)>,
}

/// Where the frames go, chosen by `--out`: `*.gif`, `*.mp4`, `*.png` with a strip of
/// `strip` frames, else a folder of PNG files; or memory, for the figures.
enum Sink {
    Frames {
        dir: PathBuf,
        next: usize,
    },
    Strip {
        path: PathBuf,
        k: usize,
        frames: Vec<Image>,
    },
    Memory(Vec<Image>),
    Gif(Box<gif::Encoder<std::io::BufWriter<std::fs::File>>>, u16),
    Mp4 {
        child: Child,
        path: PathBuf,
    },
}

impl Sink {
    fn open(out: &Path, w: u32, h: u32, fps: f64, strip: Option<usize>) -> Result<Sink> {
        let ext = out.extension().and_then(|e| e.to_str()).unwrap_or("");
        if let Some(k) = strip {
            if ext != "png" {
                bail!(
                    "{}: --strip writes one PNG image (--out X.png)",
                    out.display()
                );
            }
            if k == 0 {
                bail!("--strip 0: at least one frame");
            }
        }
        if let Some(parent) = out.parent().filter(|p| !p.as_os_str().is_empty()) {
            std::fs::create_dir_all(parent)
                .with_context(|| format!("creating {}", parent.display()))?;
        }
        match ext {
            "gif" => {
                let f = std::fs::File::create(out).with_context(|| format!("creating {}", out.display()))?;
                let mut e = gif::Encoder::new(std::io::BufWriter::new(f), w as u16, h as u16, &[])
                    .with_context(|| format!("{}: GIF header", out.display()))?;
                e.set_repeat(gif::Repeat::Infinite)?;
                // GIF delays are in hundredths of a second.
                Ok(Sink::Gif(Box::new(e), (100.0 / fps).round().max(2.0) as u16))
            }
            "mp4" => {
                if Command::new("ffmpeg").arg("-version").stdout(Stdio::null()).stderr(Stdio::null()).status().is_err() {
                    bail!(
                        "{}: MP4 needs ffmpeg on the PATH, and there is none (apt-get install ffmpeg); \
                         write a GIF (--out X.gif) or PNG frames (--out DIR) instead",
                        out.display()
                    );
                }
                let child = Command::new("ffmpeg")
                    .args(["-loglevel", "error", "-y", "-f", "rawvideo", "-pix_fmt", "rgb24"])
                    .args(["-s", &format!("{w}x{h}"), "-r", &format!("{fps}"), "-i", "-"])
                    .args(["-pix_fmt", "yuv420p", "-vf", "pad=ceil(iw/2)*2:ceil(ih/2)*2"])
                    .arg(out)
                    .stdin(Stdio::piped())
                    .spawn()
                    .context("starting ffmpeg")?;
                Ok(Sink::Mp4 { child, path: out.to_path_buf() })
            }
            "png" if strip.is_some() => Ok(Sink::Strip {
                path: out.to_path_buf(),
                k: strip.unwrap_or(1),
                frames: Vec::new(),
            }),
            "png" | "webp" | "jpg" | "jpeg" => bail!(
                "{}: --out takes a .gif or .mp4 file, X.png with --strip K, or a folder for PNG frames (frame-00000.png, ...)",
                out.display()
            ),
            _ => {
                std::fs::create_dir_all(out).with_context(|| format!("creating {}", out.display()))?;
                Ok(Sink::Frames { dir: out.to_path_buf(), next: 0 })
            }
        }
    }

    fn format(&self) -> &'static str {
        match self {
            Sink::Frames { .. } => "png-frames",
            Sink::Strip { .. } => "png-strip",
            Sink::Memory(_) => "memory",
            Sink::Gif(..) => "gif",
            Sink::Mp4 { .. } => "mp4",
        }
    }

    fn push(&mut self, img: &Image) -> Result<()> {
        match self {
            Sink::Frames { dir, next } => {
                let path = dir.join(format!("frame-{:05}.png", *next));
                write_png(&path, img)?;
                *next += 1;
            }
            Sink::Strip { frames, .. } | Sink::Memory(frames) => frames.push(img.clone()),
            Sink::Gif(e, delay) => {
                let mut f =
                    gif::Frame::from_rgb_speed(img.width as u16, img.height as u16, &img.rgb, 10);
                f.delay = *delay;
                e.write_frame(&f)?;
            }
            Sink::Mp4 { child, .. } => {
                child
                    .stdin
                    .as_mut()
                    .expect("piped")
                    .write_all(&img.rgb)
                    .context("writing to ffmpeg")?;
            }
        }
        Ok(())
    }

    /// Closes the output; the frames themselves for a memory sink.
    fn finish(self) -> Result<Vec<Image>> {
        match self {
            Sink::Mp4 { mut child, path } => {
                drop(child.stdin.take());
                let status = child.wait()?;
                if !status.success() {
                    bail!("ffmpeg failed writing {} ({status})", path.display());
                }
            }
            Sink::Strip { path, k, frames } => {
                write_png(&path, &crate::figure::strip(&frames, k)?)?
            }
            Sink::Memory(frames) => return Ok(frames),
            _ => {}
        }
        Ok(Vec::new())
    }
}

/// An RGB image as a PNG file.
pub fn write_png(path: &Path, img: &Image) -> Result<()> {
    let f = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(f), img.width, img.height);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.write_header()?.write_image_data(&img.rgb)?;
    Ok(())
}

/// Draws the source's frames into `out`.
pub fn run(a: RenderArgs) -> Result<RenderReport> {
    Ok(draw_all(a)?.0)
}

/// The source's frames, in memory (`out` is ignored).
pub fn frames(mut a: RenderArgs) -> Result<(Vec<Image>, RenderReport)> {
    a.out = None;
    let (report, images) = draw_all(a)?;
    Ok((images, report))
}

fn draw_all(a: RenderArgs) -> Result<(RenderReport, Vec<Image>)> {
    let spec = EnvSpec::new(a.task, a.assets).with_variant(a.variant.clone());
    let mut env = spec.build()?;
    Renderer::check_camera(env.sim().model(), &a.camera)?;
    let mut renderer = Renderer::new(env.sim().model(), a.width, a.height)?;
    if !(a.fps > 0.0 && a.fps <= STEPS_PER_SECOND) {
        bail!(
            "--fps {}: must be in (0, {STEPS_PER_SECOND}] (one frame per environment step at most)",
            a.fps
        );
    }
    let every = (STEPS_PER_SECOND / a.fps).round().max(1.0) as usize;
    let fps = STEPS_PER_SECOND / every as f64;
    let frames_per_episode = env.horizon() / every + 1;
    let total = match &a.source {
        Source::Policy { episodes, .. } => episodes * frames_per_episode,
        Source::Demo { set, episode } => {
            let ep = set.episodes.get(*episode).with_context(|| {
                format!(
                    "--episode {episode}: the file has {} episodes",
                    set.episodes.len()
                )
            })?;
            ep.len() / every + 1
        }
    };
    let pb = crate::progress::bar(total, "frames");
    if !a.show_progress {
        pb.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut sink = match a.out {
        Some(out) => Sink::open(out, a.width, a.height, fps, a.strip)?,
        None => Sink::Memory(Vec::new()),
    };
    let out_name = a
        .out
        .map_or("memory".to_string(), |p| p.display().to_string());
    let format = sink.format();
    let t0 = std::time::Instant::now();
    let mut frames = 0usize;
    let mut failure: Option<anyhow::Error> = None;
    let mut draw = |env: &mut Env, t: usize| {
        if !t.is_multiple_of(every) || failure.is_some() {
            return;
        }
        let r = renderer
            .render(env.sim_mut(), &a.camera)
            .map_err(anyhow::Error::from)
            .and_then(|img| sink.push(&img));
        match r {
            Ok(()) => {
                frames += 1;
                pb.inc(1);
            }
            Err(e) => failure = Some(e),
        }
    };
    let mut episodes = Vec::new();
    match &a.source {
        Source::Policy {
            policy,
            episodes: n,
            seed,
            mode,
        } => {
            let mut scratch = Scratch::default();
            for item in soil_protocol::seeds::eval_items(*seed, *n, *mode) {
                let traj = rollout_watched(&mut env, policy, 0, item, &mut scratch, &mut draw)?;
                episodes.push((
                    traj.total_reward(),
                    traj.succeeded(a.task.success_threshold()),
                ));
            }
        }
        Source::Demo { set, episode } => {
            let ep = &set.episodes[*episode];
            let (Some(init), Some(actions)) = (&ep.init_state, &ep.actions) else {
                bail!(
                    "demo {episode} cannot be played back: it needs its initial simulator state and its actions \
                     (this file has {}{}); state-only files carry neither per-step simulator states nor actions",
                    if ep.init_state.is_some() { "an initial state" } else { "no initial state" },
                    if ep.actions.is_some() { " and actions" } else { " and no actions" },
                );
            };
            let m = env.act_dim();
            let (ret, goals) = crate::demos::replay_episode(&mut env, init, actions, m, &mut draw)
                .with_context(|| format!("demo {episode}"))?;
            episodes.push((ret, goals > a.task.success_threshold()));
        }
    }
    if let Some(e) = failure {
        return Err(e.context(format!("rendering into {out_name}")));
    }
    let images = sink.finish()?;
    pb.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    let report = RenderReport {
        out: out_name,
        format,
        frames,
        width: a.width,
        height: a.height,
        fps,
        render_fps: frames as f64 / secs.max(1e-9),
        episodes,
    };
    Ok((report, images))
}
