//! The learner-side environment variants (paper §V-E, soil-lineage §2) checked on the compiled
//! model: each variant changes what it says and nothing else.

use soil_actor::variant::{geom_type, FingerMask, ObjectShape, VariantError, FINGER_BODIES};
use soil_actor::{assets, EnvSpec, EnvVariant, TaskId};
use soil_mujoco::{Model, ObjKind, Sim};
use std::path::PathBuf;

fn load(task: TaskId, v: &EnvVariant) -> Model {
    v.load(task, &assets::default_dir())
        .expect("ADROIT assets (run assets/fetch.sh)")
}

fn base(task: TaskId) -> Model {
    load(task, &EnvVariant::default())
}

fn variant(items: &[&str]) -> EnvVariant {
    EnvVariant::from_assignments(items).unwrap()
}

fn finger_body_ids(m: &Model, finger: usize) -> Vec<usize> {
    FINGER_BODIES[finger]
        .iter()
        .map(|n| m.id(ObjKind::Body, n).unwrap())
        .collect()
}

fn geoms_of(m: &Model, body: usize) -> std::ops::Range<usize> {
    let a = m.body_geomadr()[body] as usize;
    a..a + m.body_geomnum()[body] as usize
}

fn banana() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/data/objects/banana.stl");
    if p.is_file() {
        Some(p)
    } else {
        eprintln!(
            "skipped: {} not found (the mismatch banana, ../shared/data/objects)",
            p.display()
        );
        None
    }
}

#[test]
fn no_key_set_is_the_task_as_specified() {
    for task in TaskId::ALL {
        let a = Model::from_xml_path(assets::default_dir().join(task.xml_file())).unwrap();
        let b = base(task);
        assert_eq!(a.body_mass(), b.body_mass(), "{task}");
        assert_eq!(a.body_inertia(), b.body_inertia(), "{task}");
        assert_eq!(a.geom_contype(), b.geom_contype(), "{task}");
        assert_eq!(a.geom_conaffinity(), b.geom_conaffinity(), "{task}");
        assert_eq!(a.geom_rgba(), b.geom_rgba(), "{task}");
        assert_eq!(a.geom_size(), b.geom_size(), "{task}");
        assert_eq!(a.geom_friction(), b.geom_friction(), "{task}");
        assert_eq!(a.body_pos(), b.body_pos(), "{task}");
    }
    assert!(EnvVariant::default().is_default());
    assert_eq!(EnvVariant::default().label(), "standard");
    assert!(EnvVariant::default().to_assignments().is_empty());
}

#[test]
fn heavier_fingers_scale_the_22_finger_bodies_mass_and_nothing_else() {
    let m0 = base(TaskId::Relocate);
    let fingers: Vec<usize> = (0..5).flat_map(|f| finger_body_ids(&m0, f)).collect();
    assert_eq!(fingers.len(), 22);
    let total = |m: &Model| fingers.iter().map(|&b| m.body_mass()[b]).sum::<f64>();
    // soil-lineage §2: 0.311 kg of fingers
    assert!((total(&m0) - 0.311).abs() < 0.002, "{}", total(&m0));
    for f in [16.0, 32.0, 2.5] {
        for task in TaskId::ALL {
            let m0 = base(task);
            let m = load(task, &variant(&[&format!("finger_mass_scale={f}")]));
            let fingers: Vec<usize> = (0..5).flat_map(|k| finger_body_ids(&m, k)).collect();
            assert!((total(&m) - f * total(&m0)).abs() < 1e-12, "{task} ×{f}");
            for b in 0..m.nbody() {
                if !fingers.contains(&b) {
                    assert_eq!(m.body_mass()[b], m0.body_mass()[b], "{task}: body {b}");
                }
            }
            assert_eq!(
                m.body_inertia(),
                m0.body_inertia(),
                "{task}: inertia unchanged"
            );
            assert_eq!(m.geom_contype(), m0.geom_contype());
            assert_eq!(m.geom_friction(), m0.geom_friction());
        }
    }
}

#[test]
fn a_removed_finger_is_invisible_and_collides_with_nothing_but_the_explicit_pairs() {
    for mask in ["10011", "10001", "01111"] {
        let parsed: FingerMask = mask.parse().unwrap();
        for task in TaskId::ALL {
            let m0 = base(task);
            let m = load(task, &variant(&[&format!("fingers=\"{mask}\"")]));
            for finger in 0..5 {
                for b in finger_body_ids(&m, finger) {
                    for g in geoms_of(&m, b) {
                        if parsed.kept(finger) {
                            assert_eq!(m.geom_contype()[g], m0.geom_contype()[g]);
                            assert_eq!(m.geom_conaffinity()[g], m0.geom_conaffinity()[g]);
                            assert_eq!(
                                m.geom_rgba()[4 * g..4 * g + 4],
                                m0.geom_rgba()[4 * g..4 * g + 4]
                            );
                            assert_eq!(m.geom_matid()[g], m0.geom_matid()[g]);
                        } else {
                            assert_eq!((m.geom_contype()[g], m.geom_conaffinity()[g]), (0, 0));
                            assert_eq!(m.geom_condim()[g], 1);
                            assert_eq!(m.geom_rgba()[4 * g + 3], 0.0, "{task} {mask}: alpha");
                            assert_eq!(m.geom_matid()[g], -1);
                        }
                    }
                }
            }
            // Everything outside the fingers is untouched; the explicit pairs stay.
            let finger_geoms: Vec<usize> = (0..5)
                .flat_map(|f| finger_body_ids(&m, f))
                .flat_map(|b| geoms_of(&m, b))
                .collect();
            for g in (0..m.ngeom()).filter(|g| !finger_geoms.contains(g)) {
                assert_eq!(m.geom_contype()[g], m0.geom_contype()[g]);
                assert_eq!(
                    m.geom_rgba()[4 * g..4 * g + 4],
                    m0.geom_rgba()[4 * g..4 * g + 4]
                );
            }
            assert_eq!(m.npair(), m0.npair());
            assert_eq!(m.npair(), 19);
            assert_eq!(m.body_mass(), m0.body_mass());
            assert_eq!((m.nq(), m.nu()), (m0.nq(), m0.nu()));
        }
    }
    // thumb first: "01111" removes exactly the thumb's five bodies
    let m: FingerMask = "01111".parse().unwrap();
    assert!(!m.kept(0) && (1..5).all(|f| m.kept(f)));
}

/// The ball moved into the index finger's distal capsule touches it in the standard hand, and
/// nothing of the index finger once the finger is removed.
#[test]
fn the_ball_passes_through_a_removed_finger() {
    let contacts_with_index = |v: &EnvVariant| {
        let mut sim = Sim::new(load(TaskId::Relocate, v));
        sim.forward();
        let m = sim.model().clone();
        let g = m.id(ObjKind::Geom, "C_ffdistal").unwrap();
        let at = sim.geom_xpos()[3 * g..3 * g + 3].to_vec();
        let object = m.id(ObjKind::Body, "Object").unwrap();
        let origin = m.body_pos()[3 * object..3 * object + 3].to_vec();
        let tx = m.id(ObjKind::Joint, "OBJTx").unwrap();
        let adr = m.jnt_qposadr()[tx] as usize;
        for k in 0..3 {
            sim.qpos_mut()[adr + k] = at[k] - origin[k];
        }
        sim.forward();
        let ball = m.id(ObjKind::Geom, "sphere").unwrap();
        let index: Vec<usize> = finger_body_ids(&m, 1)
            .into_iter()
            .flat_map(|b| geoms_of(&m, b))
            .collect();
        sim.contact_geoms()
            .into_iter()
            .filter(|&(a, b)| {
                (a == ball && index.contains(&b)) || (b == ball && index.contains(&a))
            })
            .count()
    };
    assert!(contacts_with_index(&EnvVariant::default()) > 0);
    assert_eq!(contacts_with_index(&variant(&["fingers=10111"])), 0);
}

#[test]
fn the_box_takes_the_balls_place_with_the_balls_inertial() {
    let m0 = base(TaskId::Relocate);
    let m = load(TaskId::Relocate, &variant(&["object=box"]));
    let b = m.id(ObjKind::Body, "Object").unwrap();
    let g = m.id(ObjKind::Geom, "object").unwrap();
    assert_eq!(m.geom_type()[g], geom_type::BOX);
    assert_eq!(&m.geom_size()[3 * g..3 * g + 3], &[0.035; 3]);
    assert_eq!(m.geom_bodyid()[g] as usize, b);
    assert!((m.body_mass()[b] - 0.179594).abs() < 1e-9);
    for i in &m.body_inertia()[3 * b..3 * b + 3] {
        assert!((i - 8.80012e-05).abs() < 1e-12, "{i}");
    }
    assert_eq!(m.body_pos()[3 * b + 2], 0.035);
    assert_eq!(
        (m.nq(), m.nv(), m.nu(), m.ngeom()),
        (m0.nq(), m0.nv(), m0.nu(), m0.ngeom())
    );
    // resized: half-size and resting height follow
    let m = load(
        TaskId::Relocate,
        &variant(&["object=box", "object_size_scale=2"]),
    );
    let g = m.id(ObjKind::Geom, "object").unwrap();
    assert_eq!(&m.geom_size()[3 * g..3 * g + 3], &[0.07; 3]);
    assert_eq!(m.body_pos()[3 * b + 2], 0.07);
}

#[test]
fn the_banana_is_a_mesh_at_z_0_with_the_balls_inertial() {
    let Some(path) = banana() else { return };
    let v = EnvVariant {
        object: ObjectShape::Mesh(path),
        object_scale: Some(1.25),
        ..EnvVariant::default()
    };
    let m = load(TaskId::Relocate, &v);
    let b = m.id(ObjKind::Body, "Object").unwrap();
    let g = m.id(ObjKind::Geom, "object").unwrap();
    assert_eq!(m.geom_type()[g], geom_type::MESH);
    assert!((m.body_mass()[b] - 0.179594).abs() < 1e-9);
    assert_eq!(m.body_pos()[3 * b + 2], 0.0);
    // a banana is longer than the ball and thinner (the geom's bounding box, in its frame)
    let size = &m.geom_size()[3 * g..3 * g + 3];
    assert!(size.iter().cloned().fold(0.0, f64::max) > 0.06, "{size:?}");
    let env = EnvSpec::new(TaskId::Relocate, assets::default_dir())
        .with_variant(v)
        .build()
        .unwrap();
    assert_eq!((env.obs_dim(), env.act_dim()), (39, 30));
}

#[test]
fn friction_and_object_mass_scale_what_they_name() {
    let m0 = base(TaskId::Relocate);
    let m = load(
        TaskId::Relocate,
        &variant(&["friction_scale=0.5", "object_mass_scale=3"]),
    );
    for (a, b) in m.geom_friction().iter().zip(m0.geom_friction()) {
        assert_eq!(*a, 0.5 * b);
    }
    let o = m.id(ObjKind::Body, "Object").unwrap();
    for b in 0..m.nbody() {
        let k = if b == o { 3.0 } else { 1.0 };
        assert_eq!(m.body_mass()[b], k * m0.body_mass()[b]);
        for i in 0..3 {
            assert_eq!(
                m.body_inertia()[3 * b + i],
                k * m0.body_inertia()[3 * b + i]
            );
        }
    }
}

#[test]
fn observation_and_action_sizes_survive_every_variant() {
    let mut variants = vec![
        variant(&["finger_mass_scale=32"]),
        variant(&["fingers=10001"]),
        variant(&["finger_mass_scale=16", "fingers=10011", "friction_scale=2"]),
    ];
    for task in TaskId::ALL {
        for v in &variants {
            let env = EnvSpec::new(task, assets::default_dir())
                .with_variant(v.clone())
                .build()
                .unwrap();
            assert_eq!(
                (env.obs_dim(), env.act_dim()),
                (task.obs_dim(), task.act_dim()),
                "{task}"
            );
        }
    }
    variants.push(variant(&["object=box", "object_mass_scale=2"]));
    for v in &variants {
        let mut env = EnvSpec::new(TaskId::Relocate, assets::default_dir())
            .with_variant(v.clone())
            .build()
            .unwrap();
        // it steps: a few zero actions leave the state finite
        for _ in 0..10 {
            let s = env.step(&[0.0; 30]).unwrap();
            assert!(!s.warnings.diverged());
        }
        assert!(env.observation().iter().all(|x| x.is_finite()));
    }
}

#[test]
fn bad_variants_are_refused_naming_key_task_and_file() {
    let dir = assets::default_dir();
    let err = |v: EnvVariant, task: TaskId| v.load(task, &dir).unwrap_err().to_string();
    let e = err(variant(&["object=box"]), TaskId::Pen);
    assert!(e.contains("env.object") && e.contains("pen"), "{e}");
    let e = err(variant(&["object_mass_scale=2"]), TaskId::Door);
    assert!(
        e.contains("env.object_mass_scale") && e.contains("door"),
        "{e}"
    );
    let e = err(variant(&["finger_mass_scale=0"]), TaskId::Relocate);
    assert!(
        e.contains("env.finger_mass_scale") && e.contains("positive"),
        "{e}"
    );
    let e = err(
        variant(&["object=\"mesh:/no/such/file.stl\""]),
        TaskId::Relocate,
    );
    assert!(
        e.contains("/no/such/file.stl") && e.contains("not found"),
        "{e}"
    );

    for bad in [
        "fingers=1001",
        "fingers=\"1a011\"",
        "fingers=110011",
        "object=teapot",
        "colour=red",
    ] {
        assert!(EnvVariant::from_assignments(&[bad]).is_err(), "{bad}");
    }

    // A file that is not a mesh: MuJoCo's own error, with the file's name.
    let tmp = tempfile::tempdir().unwrap();
    let junk = tmp.path().join("junk.stl");
    std::fs::write(&junk, b"solid nothing but words\n").unwrap();
    let v = EnvVariant {
        object: ObjectShape::Mesh(junk.clone()),
        ..EnvVariant::default()
    };
    let e = match v.load(TaskId::Relocate, &dir) {
        Err(e @ VariantError::Mujoco(_)) => e.to_string(),
        other => panic!("expected MuJoCo's error, got {other:?}"),
    };
    assert!(e.contains("junk.stl"), "{e}");
}

#[test]
fn assignments_round_trip() {
    let v = variant(&[
        "env.finger_mass_scale=16",
        "fingers=10011",
        "object=banana",
        "object_scale=1.5",
        "friction_scale=0.8",
    ]);
    assert_eq!(v.fingers, "10011".parse().unwrap());
    assert_eq!(v.object, ObjectShape::Banana);
    assert_eq!(
        EnvVariant::from_assignments(&v.to_assignments()).unwrap(),
        v
    );
    assert_eq!(
        v.label(),
        "finger_mass_scale=16,fingers=10011,object=banana,object_scale=1.5,friction_scale=0.8"
    );
}

#[test]
fn banana_by_name_finds_the_shared_mesh() {
    if banana().is_none() {
        return;
    }
    let m = load(TaskId::Relocate, &variant(&["object=banana"]));
    let g = m.id(ObjKind::Geom, "object").unwrap();
    assert_eq!(m.geom_type()[g], geom_type::MESH);
}
