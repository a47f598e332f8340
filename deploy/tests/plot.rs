//! `soil plot` renders from run directories in the trainers' real format: 2 methods × 2 seeds
//! of synthetic runs, headers copied from docs/results.

use soil_deploy::plot::{load_run, plot_pair, plot_runs, PlotSpec, XAxis};
use std::path::{Path, PathBuf};

/// docs/results/door-soil-*/metrics.csv
const SOIL_HEADER: &str = "iteration,time_sampling,num_diverged,env_steps,inv_loss_train,inv_err_new,inv_err_demo,buffer_size,observe_seconds,train_seconds,label_seconds,stoc_pol_mean,stoc_pol_std,stoc_pol_max,stoc_pol_min,rollout_success,alpha,delta,time_vpg,time_npg,t_opt,kl_dist,surr_improvement,running_score,success_rate,num_samples,time_VF,VF_error_before,VF_error_after,demo_weight,k,num_demo_samples,cg_iters,time_advantages,time_update,eval_score,eval_success,eval_diverged,time_eval,time_iteration";
/// docs/results/door-npg/metrics.csv
const NPG_HEADER: &str = "iteration,time_sampling,num_diverged,env_steps,stoc_pol_mean,stoc_pol_std,stoc_pol_max,stoc_pol_min,rollout_success,alpha,delta,time_vpg,time_npg,t_opt,kl_dist,surr_improvement,running_score,success_rate,num_samples,time_VF,VF_error_before,VF_error_after,demo_weight,k,num_demo_samples,cg_iters,time_advantages,time_update,eval_score,eval_success,eval_diverged,time_eval,time_iteration";

fn config(method: &str, seed: u64, lam_1: f64) -> String {
    format!(
        "task = \"door\"\nmethod = \"{method}\"\nseed = {seed}\niterations = 100\ntrajectories = 200\neval_episodes = 25\n\
         demos = \"runs/door-human.demos\"\ncheckpoint_every = 1\n\n[learner]\nalgorithm = \"npg\"\ngamma = 0.995\n\
         lam_0 = 0.1\nlam_1 = {lam_1}\n\n[inverse]\nhidden_sizes = [\n    256,\n    256,\n]\nlabel_clip = true\n"
    )
}

/// A run of `n` iterations whose eval_success rises with `rate` (+ a seed-dependent offset).
fn write_run(root: &Path, name: &str, method: &str, seed: u64, n: usize, rate: f64) -> PathBuf {
    let dir = root.join(name);
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("config.toml"),
        config(method, seed, if method == "soil" { 0.99 } else { 0.0 }),
    )
    .unwrap();
    let header = if method == "soil" {
        SOIL_HEADER
    } else {
        NPG_HEADER
    };
    let cols: Vec<&str> = header.split(',').collect();
    let mut csv = format!("{header}\n");
    for i in 0..n {
        let success = (rate * i as f64 + seed as f64).min(100.0);
        let cells: Vec<String> = cols
            .iter()
            .map(|c| match *c {
                "iteration" | "k" => i.to_string(),
                "env_steps" | "num_samples" => (40000 - 100 * seed as usize).to_string(),
                "t_opt" => String::new(), // null in real runs
                "eval_success" | "success_rate" => format!("{success}"),
                "eval_score" | "running_score" => format!("{}", -50.0 + 30.0 * success),
                "inv_err_demo" => format!("{}", 15.0 / (1.0 + i as f64) + seed as f64 * 0.1),
                _ => "0.5".into(),
            })
            .collect();
        csv += &cells.join(",");
        csv.push('\n');
    }
    std::fs::write(dir.join("metrics.csv"), csv).unwrap();
    dir
}

fn fixture(root: &Path) -> Vec<PathBuf> {
    vec![
        write_run(root, "door-npg-s1", "npg", 1, 30, 1.0),
        write_run(root, "door-npg-s2", "npg", 2, 25, 1.5), // shorter: tail rests on one seed
        write_run(root, "door-soil-s1", "soil", 1, 30, 3.0),
        write_run(root, "door-soil-s2", "soil", 2, 30, 3.5),
    ]
}

fn png_size(path: &Path) -> (u32, u32) {
    let b = std::fs::read(path).unwrap();
    assert_eq!(
        &b[..8],
        b"\x89PNG\r\n\x1a\n",
        "{} is not a PNG",
        path.display()
    );
    assert_eq!(&b[12..16], b"IHDR");
    let be = |o: usize| u32::from_be_bytes(b[o..o + 4].try_into().unwrap());
    (be(16), be(20))
}

/// The text content of every `<text>` element of an SVG, trimmed.
fn svg_texts(svg: &str) -> Vec<String> {
    svg.split("<text")
        .skip(1)
        .filter_map(|t| {
            Some(
                t.split_once('>')?
                    .1
                    .split_once("</text>")?
                    .0
                    .trim()
                    .to_string(),
            )
        })
        .collect()
}

fn check_outputs(files: &[PathBuf], stem: &Path, size: (u32, u32), labels: &[&str]) {
    assert_eq!(
        files,
        &[stem.with_extension("png"), stem.with_extension("svg")]
    );
    assert_eq!(png_size(&files[0]), size);
    let png_len = std::fs::metadata(&files[0]).unwrap().len();
    assert!(png_len > 10_000, "PNG only {png_len} bytes");
    let svg = std::fs::read_to_string(&files[1]).unwrap();
    assert!(
        svg.len() > 5_000 && svg.starts_with("<svg"),
        "SVG: {} bytes",
        svg.len()
    );
    for l in labels {
        assert!(svg.contains(l), "SVG lacks legend label {l:?}");
    }
}

#[test]
fn two_methods_two_seeds() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = fixture(tmp.path());
    let stem = tmp.path().join("out/success");
    let spec = PlotSpec {
        out: stem.clone(),
        ..PlotSpec::default()
    };
    let files = plot_runs(&runs, &spec).unwrap();
    check_outputs(
        &files,
        &stem,
        (900, 600),
        &[
            "npg (2 seeds)",
            "soil (2 seeds)",
            "iteration",
            "eval_success",
        ],
    );

    // env steps on x, a config key in the label
    let stem = tmp.path().join("steps");
    let spec = PlotSpec {
        out: stem.clone(),
        x: XAxis::EnvSteps,
        label_keys: vec!["learner.lam_1".into()],
        ..PlotSpec::default()
    };
    let files = plot_runs(&runs, &spec).unwrap();
    check_outputs(
        &files,
        &stem,
        (900, 600),
        &[
            "soil λ1=0.99 (2 seeds)",
            "npg λ1=0 (2 seeds)",
            "environment steps",
        ],
    );

    // A learner key that config.toml leaves out at its default reads as that default; an
    // unknown key as "—".
    let keys = vec![
        "learner.bc_warm_start".into(),
        "learner.input_transform".into(),
        "learner.no_such_key".into(),
    ];
    let spec = PlotSpec {
        label_keys: keys,
        ..PlotSpec::default()
    };
    let run = load_run(&runs[0]).unwrap();
    let label = soil_deploy::plot::group_label(&run, &spec, false);
    assert!(
        label.ends_with("bc_warm_start=false input_transform=identity no_such_key=—"),
        "{label}"
    );
}

#[test]
fn pair_leaves_out_runs_without_the_column() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = fixture(tmp.path());
    let stem = tmp.path().join("pair");
    // npg runs have no inv_err_demo: the right panel has soil only; --log-y keeps the
    // negative eval_score linear
    let spec = PlotSpec {
        out: stem.clone(),
        log_y: true,
        ..PlotSpec::default()
    };
    let files = plot_pair(&runs, &spec, "eval_score", "inv_err_demo").unwrap();
    check_outputs(
        &files,
        &stem,
        (1800, 600),
        &[
            "inv_err_demo (log scale)",
            "eval_score",
            "soil (2 seeds)",
            "npg (2 seeds)",
        ],
    );
    assert!(!std::fs::read_to_string(&files[1])
        .unwrap()
        .contains("eval_score (log scale)"));

    let spec = PlotSpec {
        out: stem.clone(),
        metric: "inv_err_demo".into(),
        log_y: true,
        ..PlotSpec::default()
    };
    let files = plot_runs(&runs, &spec).unwrap();
    check_outputs(
        &files,
        &stem,
        (900, 600),
        &["inv_err_demo (log scale)", "soil (2 seeds)"],
    );
    let svg = std::fs::read_to_string(&files[1]).unwrap();
    assert!(!svg.contains("npg ("), "npg has no inv_err_demo");
    // The soil means run 0.6..15 over two decades: every decade is labelled at 1, 2, 3, 5 × 10^k,
    // the other grid lines are not.
    let texts = svg_texts(&svg);
    for label in ["0.2", "0.5", "1", "2", "5", "10"] {
        assert!(
            texts.iter().any(|t| t == label),
            "log axis lacks {label:?}: {texts:?}"
        );
    }
    assert!(
        !texts.iter().any(|t| t == "0.4" || t == "7"),
        "unlabelled lines got labels: {texts:?}"
    );
}

#[test]
fn aggregates_over_the_runs_present() {
    let tmp = tempfile::tempdir().unwrap();
    let runs: Vec<_> = fixture(tmp.path())
        .iter()
        .map(|d| load_run(d).unwrap())
        .collect();
    let c = soil_deploy::plot::curves(&runs, &PlotSpec::default(), "eval_success").unwrap();
    assert_eq!(
        c.iter().map(|c| c.label.as_str()).collect::<Vec<_>>(),
        ["npg", "soil"]
    );
    let npg = &c[0];
    assert_eq!(npg.x.len(), 30);
    assert_eq!(npg.count[24], 2);
    assert_eq!(npg.count[25], 1);
    // iteration 10: seeds give 11 and 17
    assert!((npg.mean[10] - 14.0).abs() < 1e-9);
    assert!((npg.std[10] - (18.0f64).sqrt()).abs() < 1e-9);
    // mean ± std = 14 ± 4.24 is clipped to the seeds' range
    assert_eq!((npg.lower(10), npg.upper(10)), (11.0, 17.0));
    assert!(npg.std[25].is_nan());
    assert_eq!(npg.lower(25), npg.upper(25));
}

#[test]
fn bad_metrics_name_the_file() {
    let tmp = tempfile::tempdir().unwrap();
    let mut runs = fixture(tmp.path());
    let spec = PlotSpec {
        out: tmp.path().join("x"),
        ..PlotSpec::default()
    };

    let csv = runs[1].join("metrics.csv");
    std::fs::write(&csv, format!("{NPG_HEADER}\n0,1,2\n")).unwrap();
    let e = format!("{:#}", plot_runs(&runs, &spec).unwrap_err());
    assert!(
        e.contains(&csv.display().to_string()) && e.contains("fields"),
        "{e}"
    );

    std::fs::write(&csv, "<html>not metrics</html>\n").unwrap();
    let e = format!("{:#}", plot_runs(&runs, &spec).unwrap_err());
    assert!(
        e.contains(&csv.display().to_string()) && e.contains("iteration"),
        "{e}"
    );

    std::fs::remove_file(&csv).unwrap();
    let e = format!("{:#}", plot_runs(&runs, &spec).unwrap_err());
    assert!(
        e.contains(&csv.display().to_string()) && e.contains("missing"),
        "{e}"
    );

    let e = format!(
        "{:#}",
        plot_runs(
            &runs[2..],
            &PlotSpec {
                metric: "no_such".into(),
                ..spec.clone()
            }
        )
        .unwrap_err()
    );
    assert!(e.contains("no_such"), "{e}");

    runs.push(tmp.path().join("nope"));
    let e = format!("{:#}", plot_runs(&runs[2..], &spec).unwrap_err());
    assert!(e.contains("nope"), "{e}");
    assert!(!tmp.path().join("x.png").exists());
}

/// The committed door results render (the real format, grouping by run with config keys).
/// `SOIL_PLOT_KEEP=DIR` keeps the figures there to look at.
#[test]
fn renders_docs_results() {
    let results = Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/results");
    let mut runs: Vec<PathBuf> = match std::fs::read_dir(&results) {
        Ok(rd) => rd
            .filter_map(|e| e.ok())
            .map(|e| e.path())
            .filter(|p| p.join("config.toml").is_file())
            .collect(),
        Err(_) => return, // not in this checkout
    };
    runs.retain(|p| {
        p.file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("door-")
    });
    runs.sort();
    if runs.is_empty() {
        return;
    }
    let tmp = tempfile::tempdir().unwrap();
    let out =
        std::env::var_os("SOIL_PLOT_KEEP").map_or_else(|| tmp.path().to_path_buf(), PathBuf::from);
    let spec = PlotSpec {
        out: out.join("door"),
        group_by: soil_deploy::plot::GroupBy::Run,
        ..PlotSpec::default()
    };
    let files = plot_runs(&runs, &spec).unwrap();
    assert_eq!(png_size(&files[0]), (900, 600));
    let spec = PlotSpec {
        out: out.join("door-inverse"),
        label_keys: vec![
            "learner.lam_0".into(),
            "inverse.label_clip".into(),
            "learner.init_log_std".into(),
        ],
        x: XAxis::EnvSteps,
        log_y: true,
        ..PlotSpec::default()
    };
    let files = plot_pair(&runs, &spec, "inv_err_demo", "eval_score").unwrap();
    assert_eq!(png_size(&files[0]), (1800, 600));
}

/// `soil plot` itself: the real binary on the fixture runs; a bad run directory fails with
/// its name and a non-zero exit.
#[test]
fn the_soil_plot_command() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = fixture(tmp.path());
    let stem = tmp.path().join("cli");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_soil"))
        .arg("plot")
        .args(&runs)
        .args(["--metric", "eval_score", "--x", "env-steps", "--out"])
        .arg(&stem)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let printed: Vec<PathBuf> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(PathBuf::from)
        .collect();
    assert_eq!(
        printed,
        [stem.with_extension("png"), stem.with_extension("svg")]
    );
    check_outputs(&printed, &stem, (900, 600), &["npg (2 seeds)"]);
    let bad = std::process::Command::new(env!("CARGO_BIN_EXE_soil"))
        .args(["plot", "/nonexistent/run", "--out"])
        .arg(tmp.path().join("bad"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("/nonexistent/run"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
}

/// The mismatch layout: one captioned panel per run set, one legend, colours by label.
#[test]
fn panels_side_by_side_with_captions() {
    let tmp = tempfile::tempdir().unwrap();
    let runs = fixture(tmp.path());
    // an env key in the label: present in one run set, omitted (the standard task) in the other
    let heavy = runs[2].with_file_name("door-soil-heavy-s1");
    std::fs::create_dir_all(&heavy).unwrap();
    std::fs::copy(runs[2].join("metrics.csv"), heavy.join("metrics.csv")).unwrap();
    let config = std::fs::read_to_string(runs[2].join("config.toml")).unwrap();
    std::fs::write(
        heavy.join("config.toml"),
        config + "\n[env]\nfinger_mass_scale = 16.0\n",
    )
    .unwrap();
    let stem = tmp.path().join("panels");
    let spec = PlotSpec {
        out: stem.clone(),
        label_keys: vec!["env.finger_mass_scale".into()],
        ..PlotSpec::default()
    };
    let sets = vec![
        ("standard hand".to_string(), runs.clone()),
        ("heavy hand".to_string(), vec![heavy, runs[0].clone()]),
    ];
    let files = soil_deploy::plot::plot_panels(&sets, &spec).unwrap();
    check_outputs(
        &files,
        &stem,
        (1800, 600),
        &[
            "standard hand",
            "heavy hand",
            "soil finger_mass_scale=16.0 (1 seed)",
            "soil (2 seeds)",
        ],
    );
    assert!(soil_deploy::plot::plot_panels(&[], &spec).is_err());
}
