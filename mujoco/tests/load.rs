use soil_mujoco::{MjError, Model, ObjKind, Sim};
use std::path::PathBuf;

fn assets() -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/adroit_hand");
    assert!(
        dir.join("adroit_door.xml").exists(),
        "ADROIT assets missing: run assets/fetch.sh"
    );
    dir
}

#[test]
fn version_is_2_2_2() {
    assert_eq!(soil_mujoco::version(), 222);
}

#[test]
fn all_four_tasks_load_with_expected_sizes() {
    for (file, nq, nu) in [
        ("adroit_relocate.xml", 36, 30),
        ("adroit_pen.xml", 30, 24),
        ("adroit_door.xml", 30, 28),
        ("adroit_hammer.xml", 33, 26),
    ] {
        let m = Model::from_xml_path(assets().join(file)).unwrap();
        assert_eq!((m.nq(), m.nv(), m.nu()), (nq, nq, nu), "{file}");
        assert_eq!(m.timestep(), 0.002);
    }
}

#[test]
fn string_model_resolves_includes_next_to_it() {
    let dir = assets();
    let xml = std::fs::read_to_string(dir.join("adroit_door.xml")).unwrap();
    let from_str = Model::from_xml_str(&xml, &dir).unwrap();
    let from_file = Model::from_xml_path(dir.join("adroit_door.xml")).unwrap();
    assert_eq!(from_str.nbody(), from_file.nbody());
    assert_eq!(from_str.body_mass(), from_file.body_mass());
}

#[test]
fn corrupt_xml_gives_mujoco_message() {
    let err = Model::from_xml_str("<mujoco><worldbody><body></mujoco>", assets()).unwrap_err();
    let text = err.to_string();
    assert!(matches!(err, MjError::Load { .. }), "{text}");
    assert!(text.contains("XML") || text.contains("Error"), "{text}");
    let tmp = tempfile::tempdir().unwrap();
    let bad = tmp.path().join("bad.xml");
    std::fs::write(
        &bad,
        "<mujoco><worldbody><geom type='sphere' size='-1'/></worldbody></mujoco>x",
    )
    .unwrap();
    let err = Model::from_xml_path(&bad).unwrap_err().to_string();
    assert!(err.contains("bad.xml"), "{err}");
    let err = Model::from_xml_path(tmp.path().join("missing.xml"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("missing.xml") && err.contains("no such file"),
        "{err}"
    );
}

#[test]
fn unknown_name_fails_loudly() {
    let m = Model::from_xml_path(assets().join("adroit_door.xml")).unwrap();
    assert!(m.id(ObjKind::Site, "S_grasp").is_ok());
    let err = m.id(ObjKind::Body, "no_such_body").unwrap_err().to_string();
    assert!(
        err.contains("body 'no_such_body' not found") && err.contains("adroit_door.xml"),
        "{err}"
    );
}

#[test]
fn step_reports_divergence() {
    let m = Model::from_xml_path(assets().join("adroit_door.xml")).unwrap();
    let mut sim = Sim::new(m);
    sim.forward();
    assert!(sim.step(5).is_empty());
    sim.qvel_mut()[0] = f64::NAN;
    let w = sim.step(1);
    assert!(w.diverged(), "{w}");
    assert!(
        w.to_string().contains("BADQVEL") || w.to_string().contains("BADQACC"),
        "{w}"
    );
}

#[test]
fn sim_moves_to_another_thread_and_clones_deeply() {
    let mut sim = Sim::new(Model::from_xml_path(assets().join("adroit_pen.xml")).unwrap());
    sim.step(10);
    let copy = sim.clone();
    let handle = std::thread::spawn(move || {
        let mut s = sim;
        s.step(10);
        s.qpos().to_vec()
    });
    let mut c = copy;
    c.step(10);
    assert_eq!(handle.join().unwrap(), c.qpos().to_vec());
}
