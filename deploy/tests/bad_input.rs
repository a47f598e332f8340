//! Bad input through the real `soil` binary: each case must exit non-zero with a message that
//! names the file and the problem, and must not panic.

use std::path::{Path, PathBuf};
use std::process::Command;

fn soil(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_soil"))
        .args(args)
        .output()
        .expect("run soil");
    let text =
        String::from_utf8_lossy(&out.stderr).into_owned() + &String::from_utf8_lossy(&out.stdout);
    assert!(
        !text.contains("panicked"),
        "soil panicked on {args:?}:\n{text}"
    );
    (out.status.code().unwrap_or(-1), text)
}

fn assert_fails(args: &[&str], needles: &[&str]) {
    let (code, text) = soil(args);
    assert_ne!(code, 0, "{args:?} succeeded:\n{text}");
    for n in needles {
        assert!(text.contains(n), "{args:?}: message lacks {n:?}:\n{text}");
    }
}

fn data() -> Option<PathBuf> {
    let d = soil_deploy::data::data_dir_if_present();
    if d.is_none() {
        eprintln!("skipping: no hand_dapg data (../shared/data/dapg or $SOIL_DATA)");
    }
    d
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn unknown_task_name() {
    assert_fails(
        &["eval", "--task", "spoon"],
        &["unknown task 'spoon'", "relocate, pen, door, hammer"],
    );
}

#[test]
fn missing_assets() {
    let Some(_) = data() else { return };
    assert_fails(
        &[
            "eval",
            "--task",
            "door",
            "--episodes",
            "1",
            "--assets",
            "/nonexistent/adroit",
        ],
        &["adroit_door.xml", "assets/fetch.sh"],
    );
}

#[test]
fn corrupt_xml() {
    let Some(_) = data() else { return };
    let real = soil_actor::assets::default_dir();
    let tmp = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(&real).unwrap() {
        let p = entry.unwrap().path();
        std::os::unix::fs::symlink(&p, tmp.path().join(p.file_name().unwrap())).unwrap();
    }
    let door = tmp.path().join("adroit_door.xml");
    std::fs::remove_file(&door).unwrap();
    let xml = std::fs::read_to_string(real.join("adroit_door.xml")).unwrap();
    std::fs::write(&door, &xml[..xml.len() / 2]).unwrap();
    assert_fails(
        &[
            "eval",
            "--task",
            "door",
            "--episodes",
            "1",
            "--assets",
            s(tmp.path()),
        ],
        &["MuJoCo could not load", "adroit_door.xml"],
    );
}

#[test]
fn truncated_and_garbage_pickles() {
    let Some(data) = data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(data.join("demonstrations/door-v0_demos.pickle")).unwrap();
    let cut = tmp.path().join("cut.pickle");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    assert_fails(
        &["demos", "info", s(&cut), "--task", "door"],
        &["cut.pickle", "truncated"],
    );
    let garbage = tmp.path().join("garbage.pickle");
    let mut g = vec![0x80u8, 3];
    g.extend((0..5000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8));
    std::fs::write(&garbage, &g).unwrap();
    assert_fails(
        &["demos", "info", s(&garbage), "--task", "door"],
        &["garbage.pickle"],
    );
    let pol = tmp.path().join("pol.pickle");
    let pbytes = std::fs::read(data.join("policies/door-v0.pickle")).unwrap();
    std::fs::write(&pol, &pbytes[..pbytes.len() - 100]).unwrap();
    assert_fails(
        &[
            "eval",
            "--task",
            "door",
            "--episodes",
            "1",
            "--policy",
            s(&pol),
        ],
        &["pol.pickle"],
    );
    // A soil demo file cut short.
    let demos = tmp.path().join("door.demos");
    let (code, text) = soil(&[
        "demos",
        "import",
        "--task",
        "door",
        "--out",
        s(&demos),
        "--data",
        s(&data),
    ]);
    assert_eq!(code, 0, "{text}");
    let full = std::fs::read(&demos).unwrap();
    std::fs::write(&demos, &full[..full.len() - 7]).unwrap();
    assert_fails(
        &["demos", "info", s(&demos), "--task", "door"],
        &["door.demos", "corrupt"],
    );
    // The wrong task for the file.
    assert_fails(
        &[
            "demos",
            "import",
            "--task",
            "pen",
            "--input",
            s(&data.join("demonstrations/door-v0_demos.pickle")),
            "--out",
            s(&tmp.path().join("x")),
        ],
        &["39-dim observations", "pen has 45"],
    );
}

#[test]
fn policy_json_with_wrong_sizes_or_nan() {
    let Some(data) = data() else { return };
    let tmp = tempfile::tempdir().unwrap();
    let text = std::fs::read_to_string(data.join("policies/door-v0.json")).unwrap();
    let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
    j["layers"][1]["bias"].as_array_mut().unwrap().pop();
    let short = tmp.path().join("short.json");
    std::fs::write(&short, j.to_string()).unwrap();
    assert_fails(
        &[
            "eval",
            "--task",
            "door",
            "--episodes",
            "1",
            "--policy",
            s(&short),
        ],
        &["short.json", "31", "32"],
    );

    // Python's json writes NaN/Infinity as bare tokens; both must be refused by field name.
    for (name, token, field) in [
        ("nan.json", "NaN", "log_std[3]"),
        ("inf.json", "-Infinity", "layers[0].weight[3][5]"),
    ] {
        let mut j: serde_json::Value = serde_json::from_str(&text).unwrap();
        if field.starts_with("log_std") {
            j["log_std"][3] = serde_json::json!("MARK");
        } else {
            j["layers"][0]["weight"][3][5] = serde_json::json!("MARK");
        }
        let p = tmp.path().join(name);
        std::fs::write(&p, j.to_string().replace("\"MARK\"", token)).unwrap();
        assert_fails(
            &[
                "eval",
                "--task",
                "door",
                "--episodes",
                "1",
                "--policy",
                s(&p),
            ],
            &[name, field, "not finite"],
        );
    }

    // A valid policy of another task.
    assert_fails(
        &[
            "eval",
            "--task",
            "door",
            "--episodes",
            "1",
            "--policy",
            s(&data.join("policies/pen-v0.json")),
        ],
        &["pen-v0.json", "45-dim observations", "door has 39-dim"],
    );
}

#[test]
fn a_bad_kernel_path_is_refused_and_a_resume_on_another_path_says_so() {
    let out = Command::new(env!("CARGO_BIN_EXE_soil"))
        .arg("kernels")
        .env("SOIL_KERNEL", "sse9")
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{text}");
    assert!(
        text.contains("SOIL_KERNEL=\"sse9\" is not a kernel path"),
        "{text}"
    );

    // A run made on one path and continued on another (here: the record says another path).
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("run");
    let train = |iterations: &str, resume: bool| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_soil"));
        c.args(["train", "--serial", "--task", "door", "--method", "npg"])
            .args([
                "--iterations",
                iterations,
                "--trajectories",
                "2",
                "--eval-episodes",
                "1",
            ])
            .args(["--quiet", "--out", s(&dir)]);
        if resume {
            c.arg("--resume");
        }
        let out = c.output().unwrap();
        let text = String::from_utf8_lossy(&out.stderr).into_owned();
        assert!(out.status.success(), "{text}");
        text
    };
    train("1", false);
    let here = std::fs::read_to_string(dir.join("kernel-path.txt")).unwrap();
    let other = if here.trim() == "portable" {
        "avx2"
    } else {
        "portable"
    };
    std::fs::write(dir.join("kernel-path.txt"), format!("{other}\n")).unwrap();
    let text = train("2", true);
    assert!(
        text.contains(&format!(
            "made on the {other} kernel path, continuing on {}",
            here.trim()
        )),
        "{text}"
    );
    assert_eq!(
        std::fs::read_to_string(dir.join("kernel-path.txt")).unwrap(),
        here
    );
}
