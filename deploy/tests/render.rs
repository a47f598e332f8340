//! `soil render` end to end on real MuJoCo and OSMesa: frames of a seeded episode repeat byte
//! for byte, a GIF and a demo playback are written, and bad requests fail naming the problem.
//! Skipped (saying so) where OSMesa is not installed.

use rand::SeedableRng;
use soil_actor::{assets, EnvVariant, TaskId};
use soil_deploy::render::{free_camera, run, RenderArgs, Source};
use soil_mujoco::render::{Camera, RenderError, Renderer};
use soil_nn::GaussianPolicy;
use soil_protocol::demos::DemoSet;
use soil_protocol::Mode;
use std::path::Path;

fn gl_available() -> bool {
    let m =
        soil_mujoco::Model::from_xml_path(assets::default_dir().join("adroit_pen.xml")).unwrap();
    match Renderer::new(&m, 8, 8) {
        Ok(_) => true,
        Err(RenderError::NoGl(why)) => {
            eprintln!("skipped: no OSMesa ({why})");
            false
        }
        Err(e) => panic!("{e}"),
    }
}

fn args<'a>(
    task: TaskId,
    source: Source<'a>,
    variant: &'a EnvVariant,
    out: &'a Path,
    assets: &'a Path,
) -> RenderArgs<'a> {
    RenderArgs {
        task,
        source,
        assets,
        variant,
        camera: free_camera(task),
        width: 96,
        height: 72,
        fps: 10.0,
        out: Some(out),
        strip: None,
        show_progress: false,
    }
}

/// Door's demo `episode` of `set`, played back into `out`.
fn demo<'a>(
    set: &'a DemoSet,
    episode: usize,
    out: &'a Path,
    v: &'a EnvVariant,
    assets: &'a Path,
) -> RenderArgs<'a> {
    args(TaskId::Door, Source::Demo { set, episode }, v, out, assets)
}

#[test]
fn frames_repeat_for_the_same_seed_and_differ_for_another() {
    if !gl_available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let a_dir = assets::default_dir();
    let policy = GaussianPolicy::new(45, 24, &[8], 0.0, &mut rand_pcg::Pcg64::seed_from_u64(1));
    let v = EnvVariant::default();
    let render = |name: &str, seed: u64| {
        let out = tmp.path().join(name);
        let src = Source::Policy {
            policy: &policy,
            episodes: 1,
            seed,
            mode: Mode::Train,
        };
        let rep = run(args(TaskId::Pen, src, &v, &out, &a_dir)).unwrap();
        // pen: 100 steps at 10 fps = frames at t = 0, 10, ..., 100 (or fewer on a drop)
        assert!(rep.frames >= 2 && rep.frames <= 11, "{}", rep.frames);
        let mut files: Vec<_> = std::fs::read_dir(&out)
            .unwrap()
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        assert_eq!(files.len(), rep.frames);
        files
            .iter()
            .map(|f| std::fs::read(f).unwrap())
            .collect::<Vec<_>>()
    };
    let a = render("a", 3);
    let png = &a[0];
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    assert_eq!(u32::from_be_bytes(png[16..20].try_into().unwrap()), 96);
    assert_eq!(render("b", 3), a, "same seed, other pixels");
    let c = render("c", 4);
    assert_ne!(c[1..], a[1..], "another seed, the same pictures");

    // a strip: three of those frames side by side in one PNG, 1 px apart
    let out = tmp.path().join("strip.png");
    let src = Source::Policy {
        policy: &policy,
        episodes: 1,
        seed: 3,
        mode: Mode::Train,
    };
    let mut s = args(TaskId::Pen, src, &v, &out, &a_dir);
    s.strip = Some(3);
    assert_eq!(run(s).unwrap().format, "png-strip");
    let png = std::fs::read(&out).unwrap();
    assert_eq!(
        u32::from_be_bytes(png[16..20].try_into().unwrap()),
        3 * 96 + 2
    );
    assert_eq!(u32::from_be_bytes(png[20..24].try_into().unwrap()), 72);
}

#[test]
fn a_gif_and_a_demo_played_back() {
    if !gl_available() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let a_dir = assets::default_dir();
    let v = EnvVariant::default();
    // a demo recorded here: door with a random policy, its actions and initial state kept
    let policy = GaussianPolicy::new(39, 28, &[8], 0.0, &mut rand_pcg::Pcg64::seed_from_u64(2));
    let (set, _) = soil_deploy::demos::record(soil_deploy::demos::RecordArgs {
        task: TaskId::Door,
        policy: &policy,
        policy_name: "random".into(),
        episodes: 1,
        seed: 5,
        only_successful: false,
        with_actions: true,
        threads: 1,
        assets: &a_dir,
        variant: &v,
    })
    .unwrap();
    let gif = tmp.path().join("demo.gif");
    let rep = run(demo(&set, 0, &gif, &v, &a_dir)).unwrap();
    assert_eq!(rep.format, "gif");
    assert_eq!(rep.frames, 21); // 200 steps at 10 fps, t = 0 included
    let bytes = std::fs::read(&gif).unwrap();
    assert!(
        bytes.starts_with(b"GIF89a") && bytes.len() > 10_000,
        "{} bytes",
        bytes.len()
    );
    // the played-back return is the recorded one (rewards are stored as f32)
    let recorded: f64 = set.episodes[0].rewards.iter().sum();
    let played = rep.episodes[0].0;
    assert!(
        (played - recorded).abs() < 1e-4 * recorded.abs().max(1.0),
        "{played} vs {recorded}"
    );

    // a state-only demo cannot be played back, and says why
    let mut state_only = set.clone();
    state_only.episodes[0].actions = None;
    let e = run(demo(&state_only, 0, &tmp.path().join("x.gif"), &v, &a_dir))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("cannot be played back") && e.contains("no actions"),
        "{e}"
    );
    let e = run(demo(&set, 3, &tmp.path().join("y.gif"), &v, &a_dir))
        .unwrap_err()
        .to_string();
    assert!(e.contains("--episode 3") && e.contains("1 episodes"), "{e}");
    // a bad camera, a bad extension
    let mut a = demo(&set, 0, &gif, &v, &a_dir);
    a.camera = Camera::Named("view_9".into());
    let e = run(a).unwrap_err().to_string();
    assert!(e.contains("view_9") && e.contains("vil_camera"), "{e}");
    let png = tmp.path().join("one.png");
    let e = run(demo(&set, 0, &png, &v, &a_dir))
        .unwrap_err()
        .to_string();
    assert!(e.contains(".gif or .mp4"), "{e}");
}
