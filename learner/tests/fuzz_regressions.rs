//! Inputs the fuzzer (fuzz/, target `learner_state`) found to crash the learner's checkpoint
//! decoder, kept in fuzz/regressions/learner_state/: each must now be refused with an error.

use soil_learner::Learner;

#[test]
fn learner_state_regressions_are_refused_without_panicking() {
    let dir =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../fuzz/regressions/learner_state");
    let mut n = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let bytes = std::fs::read(&path).unwrap();
        let r = std::panic::catch_unwind(|| Learner::from_bytes(&bytes).map(|_| ()));
        match r {
            Ok(Err(e)) => println!("{}: refused: {e}", path.display()),
            Ok(Ok(())) => panic!("{}: accepted", path.display()),
            Err(_) => panic!("{}: the decoder panicked", path.display()),
        }
        n += 1;
    }
    assert!(n > 0, "no regression inputs in {}", dir.display());
}
