//! What the kernel knows about a process, read from `/proc` (Linux only): CPU time, peak
//! resident memory, and the shared memory it maps. A [`Sampler`] thread watches the children
//! of this process while a benchmark runs, because a child's `/proc` entry goes when it exits.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// One reading of one process.
#[derive(Clone, Debug, Default)]
pub struct Reading {
    /// `comm`: the executable's name (15 characters at most).
    pub name: String,
    /// utime + stime, in seconds.
    pub cpu_s: f64,
    /// VmHWM: the kernel's peak resident set size, bytes.
    pub peak_rss: u64,
    /// VmRSS: the resident set size now, bytes.
    pub rss: u64,
    /// Sum of the sizes of the mappings of files under /dev/shm (iceoryx2's segments), bytes.
    pub shm_mapped: u64,
}

fn ticks_per_s() -> f64 {
    // SAFETY: sysconf has no preconditions.
    let t = unsafe { libc::sysconf(libc::_SC_CLK_TCK) };
    if t > 0 {
        t as f64
    } else {
        100.0
    }
}

/// Reads `/proc/<pid>`; None when the process is gone (or not readable).
pub fn read(pid: u32) -> Option<Reading> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    // "pid (comm) state ppid ... utime stime": comm may hold spaces, so split at the last ')'.
    let (head, rest) = stat.rsplit_once(')')?;
    let name = head.split_once('(')?.1.to_string();
    let f: Vec<&str> = rest.split_whitespace().collect();
    // rest[0] is field 3 (state); utime is field 14, stime 15.
    let utime: f64 = f.get(11)?.parse().ok()?;
    let stime: f64 = f.get(12)?.parse().ok()?;
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let kb = |key: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(key))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<u64>().ok())
            .map_or(0, |kb| kb * 1024)
    };
    let (peak_rss, rss) = (kb("VmHWM:"), kb("VmRSS:"));
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).unwrap_or_default();
    let shm_mapped = maps
        .lines()
        .filter(|l| l.contains(" /dev/shm/"))
        .filter_map(|l| {
            let (lo, hi) = l.split_whitespace().next()?.split_once('-')?;
            Some(u64::from_str_radix(hi, 16).ok()? - u64::from_str_radix(lo, 16).ok()?)
        })
        .sum();
    Some(Reading {
        name,
        cpu_s: (utime + stime) / ticks_per_s(),
        peak_rss,
        rss,
        shm_mapped,
    })
}

/// The files under /dev/shm that `pid` maps (iceoryx2's segments of the services it uses).
pub fn shm_files(pid: u32) -> Vec<std::path::PathBuf> {
    let maps = std::fs::read_to_string(format!("/proc/{pid}/maps")).unwrap_or_default();
    let mut files: Vec<std::path::PathBuf> = maps
        .lines()
        .filter_map(|l| l.find(" /dev/shm/").map(|i| l[i + 1..].trim().into()))
        .collect();
    files.sort();
    files.dedup();
    files
}

/// The pids of the direct children of `parent`.
pub fn children(parent: u32) -> Vec<u32> {
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return vec![];
    };
    dir.filter_map(|e| e.ok()?.file_name().to_str()?.parse::<u32>().ok())
        .filter(|&pid| read_ppid(pid) == Some(parent))
        .collect()
}

fn read_ppid(pid: u32) -> Option<u32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit_once(')')?
        .1
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// The largest values seen of one process over its life.
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Peak {
    pub name: String,
    pub pid: u32,
    pub peak_rss_bytes: u64,
    pub peak_shm_mapped_bytes: u64,
    pub cpu_s: f64,
}

/// The machine's idle time so far (idle + iowait of every core), seconds; None off Linux.
pub fn machine_idle_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let f: Vec<f64> = stat
        .lines()
        .next()?
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    Some((f.get(3)? + f.get(4)?) / ticks_per_s())
}

/// Where the CPU went while the actors sampled and while they waited (the critical path):
/// a polling interval counts as sampling when the actors together used more than half a core
/// in it. Per process name, core-seconds; `idle_core_s` the machine's idle cores over the same
/// intervals (what training beside the actors could use for free).
#[derive(Clone, Debug, Default, serde::Serialize)]
pub struct Phases {
    pub sampling_s: f64,
    pub waiting_s: f64,
    pub sampling_cpu_s: BTreeMap<String, f64>,
    pub waiting_cpu_s: BTreeMap<String, f64>,
    pub sampling_idle_core_s: f64,
    pub waiting_idle_core_s: f64,
}

/// Polls the children of this process every `period` until dropped or [`Sampler::finish`]ed.
pub struct Sampler {
    stop: Arc<AtomicBool>,
    peaks: Arc<Mutex<BTreeMap<u32, Peak>>>,
    phases: Arc<Mutex<Phases>>,
    handle: Option<JoinHandle<()>>,
}

impl Sampler {
    pub fn start(period: Duration) -> Sampler {
        let stop = Arc::new(AtomicBool::new(false));
        let peaks: Arc<Mutex<BTreeMap<u32, Peak>>> = Arc::default();
        let phases: Arc<Mutex<Phases>> = Arc::default();
        let (s, p, ph) = (stop.clone(), peaks.clone(), phases.clone());
        let me = std::process::id();
        let handle = std::thread::spawn(move || {
            let mut last: BTreeMap<u32, f64> = BTreeMap::new();
            let (mut t_last, mut idle_last) = (std::time::Instant::now(), machine_idle_s());
            while !s.load(Ordering::Relaxed) {
                let mut delta: BTreeMap<String, f64> = BTreeMap::new();
                for pid in children(me) {
                    if let Some(r) = read(pid) {
                        if let Some(prev) = last.insert(pid, r.cpu_s) {
                            *delta.entry(r.name.clone()).or_default() += r.cpu_s - prev;
                        }
                        let mut map = p.lock().expect("sampler lock");
                        let e = map.entry(pid).or_insert_with(|| Peak {
                            pid,
                            ..Peak::default()
                        });
                        // The latest name: between fork and exec a child still has its parent's.
                        e.name = r.name;
                        e.peak_rss_bytes = e.peak_rss_bytes.max(r.peak_rss);
                        e.peak_shm_mapped_bytes = e.peak_shm_mapped_bytes.max(r.shm_mapped);
                        e.cpu_s = e.cpu_s.max(r.cpu_s);
                    }
                }
                let (now, idle) = (std::time::Instant::now(), machine_idle_s());
                let dt = now.duration_since(t_last).as_secs_f64();
                if !delta.is_empty() {
                    let mut guard = ph.lock().expect("sampler lock");
                    let f = &mut *guard;
                    let sampling = delta.get("soil-actor").copied().unwrap_or(0.0) > 0.5 * dt;
                    let idle_d = match (idle, idle_last) {
                        (Some(a), Some(b)) => a - b,
                        _ => 0.0,
                    };
                    let (wall, cpu, idle_sum) = if sampling {
                        (
                            &mut f.sampling_s,
                            &mut f.sampling_cpu_s,
                            &mut f.sampling_idle_core_s,
                        )
                    } else {
                        (
                            &mut f.waiting_s,
                            &mut f.waiting_cpu_s,
                            &mut f.waiting_idle_core_s,
                        )
                    };
                    *wall += dt;
                    *idle_sum += idle_d;
                    for (name, d) in delta {
                        *cpu.entry(name).or_default() += d;
                    }
                }
                (t_last, idle_last) = (now, idle);
                std::thread::sleep(period);
            }
        });
        Sampler {
            stop,
            peaks,
            phases,
            handle: Some(handle),
        }
    }

    /// Stops polling; every child seen, by pid, and where the CPU went ([`Phases`]).
    pub fn finish(mut self) -> (Vec<Peak>, Phases) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
        let peaks = self
            .peaks
            .lock()
            .expect("sampler lock")
            .values()
            .cloned()
            .collect();
        (peaks, self.phases.lock().expect("sampler lock").clone())
    }
}

impl Drop for Sampler {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_this_process() {
        let r = read(std::process::id()).expect("own /proc entry");
        assert!(
            r.peak_rss > 1 << 20,
            "peak RSS {} of a test binary",
            r.peak_rss
        );
        assert!(r.cpu_s >= 0.0);
        assert_eq!(
            read_ppid(std::process::id()),
            Some(std::os::unix::process::parent_id())
        );
    }

    #[test]
    fn sees_a_child_and_its_cpu() {
        let sampler = Sampler::start(Duration::from_millis(20));
        let mut child = std::process::Command::new("sh")
            .args(["-c", "i=0; while [ $i -lt 200000 ]; do i=$((i+1)); done"])
            .spawn()
            .unwrap();
        let pid = child.id();
        child.wait().unwrap();
        let (peaks, phases) = sampler.finish();
        let p = peaks
            .iter()
            .find(|p| p.pid == pid)
            .expect("the child was sampled");
        assert_eq!(p.name, "sh");
        assert!(p.peak_rss_bytes > 0);
        // No actor ran: every interval is "waiting", and the shell's CPU is counted there.
        assert_eq!(phases.sampling_s, 0.0);
        assert!(phases.waiting_s > 0.0, "{phases:?}");
        let sh = phases.waiting_cpu_s.get("sh").copied().unwrap_or(0.0);
        assert!(
            sh > 0.0 && sh <= p.cpu_s + 1e-9,
            "{phases:?} against {}",
            p.cpu_s
        );
    }
}
