//! Links Debian's `libmujoco.so` (package `libmujoco-dev`, MuJoCo 2.2.2).
//! `MUJOCO_LIB_DIR` points at another directory holding `libmujoco.so` of the same version.
use std::path::Path;

fn main() {
    println!("cargo:rerun-if-env-changed=MUJOCO_LIB_DIR");
    let dir =
        std::env::var("MUJOCO_LIB_DIR").unwrap_or_else(|_| "/usr/lib/x86_64-linux-gnu".into());
    let found = Path::new(&dir).join("libmujoco.so").exists()
        || ["/usr/lib", "/usr/lib/aarch64-linux-gnu", "/usr/local/lib"]
            .iter()
            .any(|d| Path::new(d).join("libmujoco.so").exists());
    if !found {
        println!(
            "cargo:warning=libmujoco.so not found (looked in {dir} and the usual lib dirs). \
             Install MuJoCo 2.2.2 with `sudo apt-get install libmujoco-dev`, or set MUJOCO_LIB_DIR."
        );
    }
    println!("cargo:rustc-link-search=native={dir}");
    println!("cargo:rustc-link-lib=dylib=mujoco");
}
