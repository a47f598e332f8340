//! Run-time choice of the kernel path behind [`crate::simd_dispatch!`] and the blocked products.
//!
//! The CPU picks the widest path it has, unless `SOIL_KERNEL=portable|avx2|avx512` forces one
//! (`auto` or unset: the CPU's choice). Forcing lets every path be tested on any machine that
//! has it: an AVX-512 machine also runs the AVX2 and portable code, so users' AVX2-only CPUs
//! are not the first to run them. The choice is made once per process.
//!
//! What each path means:
//! * `avx512`: soil's AVX-512 kernels, the blocked loops for every product.
//! * `avx2`: soil's AVX2+FMA kernels; products larger than 5 in every dimension go to
//!   matrixmultiply (its AVX2 kernel is better tuned than ours, `crate::mlp`), which picks its
//!   own micro-kernel at run time.
//! * `portable`: baseline x86-64 (or any other architecture's) code, no FMA; products as on
//!   the AVX2 path (matrixmultiply, whose own run-time detection picks SSE2, AVX2 or NEON, is
//!   not steered by `SOIL_KERNEL`).

use std::fmt;
use std::sync::OnceLock;

/// One of the kernel paths, narrowest first.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum KernelPath {
    /// Baseline code, no FMA.
    Portable,
    /// AVX2 with FMA.
    Avx2,
    /// AVX-512F (with AVX2 and FMA).
    Avx512,
}

impl KernelPath {
    /// Every path, narrowest first.
    pub const ALL: [KernelPath; 3] = [KernelPath::Portable, KernelPath::Avx2, KernelPath::Avx512];

    /// The name `SOIL_KERNEL` takes.
    pub fn name(self) -> &'static str {
        match self {
            KernelPath::Portable => "portable",
            KernelPath::Avx2 => "avx2",
            KernelPath::Avx512 => "avx512",
        }
    }

    /// Whether this CPU can run the path.
    pub fn supported(self) -> bool {
        match self {
            KernelPath::Portable => true,
            KernelPath::Avx2 => detect_avx2_fma(),
            KernelPath::Avx512 => detect_avx512(),
        }
    }

    /// The paths this CPU can run, narrowest first.
    pub fn available() -> Vec<KernelPath> {
        Self::ALL.into_iter().filter(|p| p.supported()).collect()
    }

    /// The widest path this CPU has.
    pub fn detected() -> KernelPath {
        *Self::available()
            .last()
            .expect("portable is always available")
    }
}

impl fmt::Display for KernelPath {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The environment variable that forces a path.
pub const KERNEL_ENV: &str = "SOIL_KERNEL";

/// The path a value of `SOIL_KERNEL` asks for (None or `auto`: the CPU's choice); an unknown
/// name or a path this CPU lacks is an error that says so.
pub fn parse_kernel_env(value: Option<&str>) -> Result<KernelPath, String> {
    let v = match value.map(str::trim) {
        None | Some("") | Some("auto") => return Ok(KernelPath::detected()),
        Some(v) => v,
    };
    let path = KernelPath::ALL
        .into_iter()
        .find(|p| p.name() == v)
        .ok_or_else(|| {
            format!("{KERNEL_ENV}={v:?} is not a kernel path (auto, portable, avx2 or avx512)")
        })?;
    if !path.supported() {
        let have: Vec<&str> = KernelPath::available().iter().map(|p| p.name()).collect();
        return Err(format!(
            "{KERNEL_ENV}={v}: this CPU lacks {v} (it has {})",
            have.join(", ")
        ));
    }
    Ok(path)
}

/// The path chosen from `SOIL_KERNEL` without fixing it: what [`kernel_path`] will return.
/// Binaries call it first so that a bad value is a clean error, not a panic later.
pub fn kernel_from_env() -> Result<KernelPath, String> {
    parse_kernel_env(std::env::var(KERNEL_ENV).ok().as_deref())
}

/// The path every kernel of this process runs (fixed at the first call).
///
/// # Panics
/// When `SOIL_KERNEL` names an unknown path or one the CPU lacks (see [`kernel_from_env`]).
pub fn kernel_path() -> KernelPath {
    static PATH: OnceLock<KernelPath> = OnceLock::new();
    *PATH.get_or_init(|| kernel_from_env().unwrap_or_else(|e| panic!("{e}")))
}

/// The AVX-512 path runs.
#[inline]
pub fn has_avx512() -> bool {
    kernel_path() == KernelPath::Avx512
}

/// The AVX2+FMA path (or the AVX-512 one, which includes it) runs.
#[inline]
pub fn has_avx2_fma() -> bool {
    kernel_path() >= KernelPath::Avx2
}

/// For benchmarks that report every path in one run: with `SOIL_KERNEL` unset, runs this
/// executable again (same arguments) once per path the CPU has, with `SOIL_KERNEL` set, and
/// returns true (the caller then exits: the children did the work). With it set, prints the
/// path in use and returns false (the caller runs its body).
pub fn rerun_on_every_path() -> bool {
    if std::env::var_os(KERNEL_ENV).is_some() {
        println!("kernel path: {}", kernel_path());
        return false;
    }
    let exe = std::env::current_exe().expect("the path of this executable");
    let args: Vec<String> = std::env::args().skip(1).collect();
    for p in KernelPath::available() {
        println!("\n== {KERNEL_ENV}={p}");
        let status = std::process::Command::new(&exe)
            .args(&args)
            .env(KERNEL_ENV, p.name())
            .status()
            .expect("running the benchmark on one kernel path");
        assert!(status.success(), "the {p} run failed: {status}");
    }
    true
}

fn detect_avx512() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512f") && detect_avx2_fma()
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

fn detect_avx2_fma() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_environment_picks_a_path_or_says_why_not() {
        assert_eq!(parse_kernel_env(None), Ok(KernelPath::detected()));
        assert_eq!(parse_kernel_env(Some("auto")), Ok(KernelPath::detected()));
        assert_eq!(parse_kernel_env(Some("portable")), Ok(KernelPath::Portable));
        let e = parse_kernel_env(Some("sse9")).unwrap_err();
        assert!(
            e.contains("SOIL_KERNEL=\"sse9\"") && e.contains("avx512"),
            "{e}"
        );
        for p in KernelPath::ALL {
            let r = parse_kernel_env(Some(p.name()));
            if p.supported() {
                assert_eq!(r, Ok(p));
            } else {
                let e = r.unwrap_err();
                assert!(e.contains("this CPU lacks"), "{e}");
            }
        }
    }
}
