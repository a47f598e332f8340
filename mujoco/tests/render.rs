//! Offscreen rendering through MuJoCo's renderer on OSMesa: frames of every task have the size
//! asked for, are not blank, change when the state changes, and repeat byte for byte.

use soil_mujoco::render::{Camera, Image, RenderError, Renderer};
use soil_mujoco::{Model, ObjKind, Sim};
use std::path::PathBuf;

fn model(file: &str) -> Model {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../assets/adroit_hand");
    Model::from_xml_path(dir.join(file)).expect("ADROIT assets (run assets/fetch.sh)")
}

/// The renderer, or None (the test is skipped, saying why) where OSMesa is not installed.
fn renderer(m: &Model, w: u32, h: u32) -> Option<Renderer> {
    match Renderer::new(m, w, h) {
        Ok(r) => Some(r),
        Err(RenderError::NoGl(why)) => {
            eprintln!("skipped: no OSMesa ({why}); deploy/setup.sh installs libosmesa6-dev");
            None
        }
        Err(e) => panic!("{e}"),
    }
}

fn distinct_colours(img: &Image) -> usize {
    let mut c: Vec<[u8; 3]> = img.rgb.chunks(3).map(|p| [p[0], p[1], p[2]]).collect();
    c.sort_unstable();
    c.dedup();
    c.len()
}

fn differing_pixels(a: &Image, b: &Image) -> usize {
    a.rgb
        .chunks(3)
        .zip(b.rgb.chunks(3))
        .filter(|(x, y)| x != y)
        .count()
}

#[test]
fn every_task_renders_a_picture_that_moves_with_the_state_and_repeats() {
    for (file, object_joint) in [
        ("adroit_relocate.xml", "OBJTz"),
        ("adroit_door.xml", "door_hinge"),
        ("adroit_pen.xml", "OBJRx"),
        ("adroit_hammer.xml", "OBJRx"),
    ] {
        let m = model(file);
        let Some(mut r) = renderer(&m, 160, 120) else {
            return;
        };
        let mut sim = Sim::new(m.clone());
        sim.forward();
        let cam = Camera::Free {
            lookat: [0.0, -0.2, 0.2],
            distance: 1.2,
            azimuth: 90.0,
            elevation: -30.0,
        };
        let a = r.render(&mut sim, &cam).unwrap();
        assert_eq!((a.width, a.height, a.rgb.len()), (160, 120, 160 * 120 * 3));
        assert!(
            distinct_colours(&a) > 200,
            "{file}: blank frame ({} colours)",
            distinct_colours(&a)
        );
        assert_eq!(
            r.render(&mut sim, &cam).unwrap(),
            a,
            "{file}: same state, other pixels"
        );
        // the object moves: its pixels change
        let j = m.id(ObjKind::Joint, object_joint).unwrap();
        let adr = m.jnt_qposadr()[j] as usize;
        sim.qpos_mut()[adr] += 0.3;
        sim.forward();
        let b = r.render(&mut sim, &cam).unwrap();
        assert!(
            differing_pixels(&a, &b) > 50,
            "{file}: moving {object_joint} changed nothing"
        );
    }
}

#[test]
fn named_cameras_and_bad_ones() {
    let m = model("adroit_relocate.xml");
    let Some(mut r) = renderer(&m, 64, 48) else {
        return;
    };
    let mut sim = Sim::new(m.clone());
    sim.forward();
    let fixed = r.render(&mut sim, &Camera::Named("fixed".into())).unwrap();
    let vil = r
        .render(&mut sim, &Camera::Named("vil_camera".into()))
        .unwrap();
    assert!(
        differing_pixels(&fixed, &vil) > 100,
        "two cameras, one picture"
    );
    let e = r
        .render(&mut sim, &Camera::Named("nope".into()))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("nope") && e.contains("fixed") && e.contains("vil_camera"),
        "{e}"
    );
    assert!(matches!(
        Renderer::new(&m, 0, 10),
        Err(RenderError::Size(0, 10))
    ));
}
