//! The CPU this process runs on, as far as it decides which kernels run and so which model
//! directory is fastest: the classes of the performance report (`docs/performance.md`) and the
//! flags behind them.
//!
//! The flags are the kernel's, from /proc/cpuinfo (`flags` on x86, `Features` on ARM): AMX's
//! detection is not stable in Rust's standard library. Where the file is missing, the features
//! Rust detects stand in, under the kernel's names.

use std::sync::OnceLock;

use serde::Serialize;

/// The flags that decide which of ONNX Runtime's and OpenVINO's kernels run, as /proc/cpuinfo
/// names them.
const KERNEL_FLAGS: [&str; 12] = [
    "avx2",
    "fma",
    "f16c",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx_vnni",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_int8",
    "amx_bf16",
];

/// A CPU class of the performance report: which kernels multiply.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Class {
    /// Any `amx_*` flag: int8 and bf16 on AMX tiles.
    Amx,
    /// `avx512f`, no AMX.
    Avx512,
    /// `avx2`, no `avx512f`.
    Avx2,
    /// No AVX2: none of the report's classes.
    Other,
}

impl Class {
    /// The report's key for the class (`docs/performance-results/KEY….json`).
    pub fn key(self) -> &'static str {
        match self {
            Class::Amx => "amx",
            Class::Avx512 => "avx512",
            Class::Avx2 => "avx2",
            Class::Other => "other",
        }
    }

    /// The class as the report's headings name it.
    pub fn title(self) -> &'static str {
        match self {
            Class::Amx => "AMX",
            Class::Avx512 => "AVX-512 without AMX",
            Class::Avx2 => "AVX2 without AVX-512",
            Class::Other => "without AVX2",
        }
    }
}

/// The class of a CPU with these flags (the report's rule, `scripts/perf_report/classes.py`).
pub fn class_of<S: AsRef<str>>(flags: &[S]) -> Class {
    let has = |f: &str| flags.iter().any(|x| x.as_ref() == f);
    if flags.iter().any(|x| x.as_ref().starts_with("amx_")) {
        Class::Amx
    } else if has("avx512f") {
        Class::Avx512
    } else if has("avx2") {
        Class::Avx2
    } else {
        Class::Other
    }
}

/// What multiplies int8 with these flags: `amx`, `vnni`, `avx2` or `other`. The fastest int8
/// recipe depends on it, and `quantize` records the one it measured on as the manifest's
/// `source.int8_chosen_on` (the same names: `export/wint3r_export/cpu.py`).
pub fn int8_kernels_of<S: AsRef<str>>(flags: &[S]) -> &'static str {
    let has = |f: &str| flags.iter().any(|x| x.as_ref() == f);
    if has("amx_int8") {
        "amx"
    } else if has("avx512_vnni") || has("avx_vnni") {
        "vnni"
    } else if has("avx2") {
        "avx2"
    } else {
        "other"
    }
}

/// This CPU's int8 kernels ([`int8_kernels_of`]).
pub fn int8_kernels() -> &'static str {
    int8_kernels_of(flags())
}

/// The int8 kernels' name in a sentence.
fn int8_words(kernels: &str) -> &'static str {
    match kernels {
        "amx" => "AMX tiles",
        "vnni" => "VNNI",
        "avx2" => "AVX2 without VNNI",
        _ => "neither AVX2 nor VNNI",
    }
}

/// A note for a model directory whose int8 recipe was measured on other int8 kernels than this
/// CPU's (its manifest's `source`): another recipe may be faster or closer to fp32 here.
pub fn int8_recipe_note(source: &serde_json::Value) -> Option<String> {
    let chosen = source.get("int8_chosen_on")?.as_str()?;
    let here = int8_kernels();
    (chosen != here).then(|| {
        format!(
            "this int8 directory's recipe was chosen by measuring int8 on {}, and this CPU \
             multiplies int8 on {}: a recipe measured here (`wint3r_export.cli quantize FP32_DIR \
             --out DIR --recipe auto`) may be faster or closer to fp32",
            int8_words(chosen),
            int8_words(here)
        )
    })
}

/// Whether a CPU with these flags multiplies bf16 natively (AVX512-BF16; AMX CPUs have it too).
fn native_bf16_of<S: AsRef<str>>(flags: &[S]) -> bool {
    flags
        .iter()
        .any(|f| matches!(f.as_ref(), "avx512_bf16" | "amx_bf16"))
}

/// Whether this CPU multiplies bf16 natively. Without it OpenVINO's CPU plugin still follows a
/// bf16 precision hint, through emulated kernels: on a 2-core AVX-512 Xeon without BF16 the tiny
/// model's decoder step at 512×384 took 19–20 s there, against 0.22–0.35 s for the same graph on
/// ONNX Runtime's fp32 kernels.
pub fn native_bf16() -> bool {
    native_bf16_of(flags())
}

/// What int8 and bf16 products run on with these flags, in a few words.
pub fn kernels_of<S: AsRef<str>>(flags: &[S]) -> String {
    let has = |f: &str| flags.iter().any(|x| x.as_ref() == f);
    let int8 = format!("int8 on {}", int8_words(int8_kernels_of(flags)));
    let bf16 = if has("amx_bf16") {
        "bf16 on AMX tiles"
    } else if native_bf16_of(flags) {
        "bf16 on AVX512-BF16"
    } else {
        "bf16 emulated (OpenVINO bf16 refused without --allow-emulated-bf16)"
    };
    format!("{int8}, {bf16}")
}

/// /proc/cpuinfo, read once; None where it cannot be read.
fn cpuinfo() -> Option<&'static str> {
    static TEXT: OnceLock<Option<String>> = OnceLock::new();
    TEXT.get_or_init(|| std::fs::read_to_string("/proc/cpuinfo").ok())
        .as_deref()
}

/// The value of the first /proc/cpuinfo line whose key starts with one of `keys`.
fn cpuinfo_field(keys: &[&str]) -> Option<&'static str> {
    cpuinfo()?
        .lines()
        .find(|l| keys.iter().any(|k| l.starts_with(k)))
        .and_then(|l| l.split_once(':'))
        .map(|(_, v)| v.trim())
}

/// Every flag of this CPU, sorted, each once.
pub fn flags() -> &'static [String] {
    static FLAGS: OnceLock<Vec<String>> = OnceLock::new();
    FLAGS.get_or_init(|| {
        let mut f = cpuinfo_field(&["flags", "Features"])
            .map(|v| v.split_whitespace().map(str::to_string).collect())
            .unwrap_or_else(detected_features);
        f.sort_unstable();
        f.dedup();
        f
    })
}

/// The CPU's name as /proc/cpuinfo gives it (`model name`), if it does.
pub fn model_name() -> Option<&'static str> {
    cpuinfo_field(&["model name"])
}

/// This CPU's class.
pub fn class() -> Class {
    class_of(flags())
}

/// The CPU as run.json records it: timings mean little without it.
#[derive(Clone, Debug, Serialize)]
pub struct CpuInfo {
    /// The report's class key: `amx`, `avx512`, `avx2` or `other`.
    pub class: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub model: Option<&'static str>,
    /// The flags among those that decide the kernels.
    pub flags: Vec<&'static str>,
}

/// This CPU, for run.json.
pub fn info() -> CpuInfo {
    let all = flags();
    CpuInfo {
        class: class().key(),
        model: model_name(),
        flags: KERNEL_FLAGS
            .into_iter()
            .filter(|k| all.iter().any(|f| f == k))
            .collect(),
    }
}

/// One line for `wint3r --version` and `wint3r info`: the class, the CPU, the flags that decide
/// the kernels and what they mean for the precision modes.
pub fn describe() -> String {
    let i = info();
    format!(
        "{} ({}{}): {}",
        class().title(),
        i.model.map(|m| format!("{m}; ")).unwrap_or_default(),
        if i.flags.is_empty() {
            "none of the kernels' flags".to_string()
        } else {
            i.flags.join(" ")
        },
        kernels_of(flags())
    )
}

/// The default number of ONNX Runtime threads: one per physical core this process may run on
/// (the CPUs of its affinity mask, SMT siblings counted once, as ONNX Runtime's own default
/// counts them: its products gain little from a core's second thread), but at least two where
/// two CPUs are usable, and no more than the CPU quota allows (`available_parallelism`, which
/// reads the cgroup's limit).
pub fn default_threads() -> usize {
    let available = std::thread::available_parallelism().map_or(1, |n| n.get());
    let physical = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
                .and_then(|list| cpu_list(list.trim()))
        })
        .and_then(|cpus| physical_cores(&cpus));
    physical
        .unwrap_or(available)
        .max(available.min(2))
        .min(available)
        .max(1)
}

/// The CPUs of a kernel CPU list (`0-3,8,10-11`); None if it does not parse.
fn cpu_list(list: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in list.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b) = (a.parse::<usize>().ok()?, b.parse::<usize>().ok()?);
                if b < a || b - a > 1 << 16 {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.parse().ok()?),
        }
    }
    (!out.is_empty()).then_some(out)
}

/// How many distinct (package, core) pairs these CPUs sit on, from sysfs; None if any is
/// missing.
fn physical_cores(cpus: &[usize]) -> Option<usize> {
    let read = |cpu: usize, what: &str| {
        std::fs::read_to_string(format!("/sys/devices/system/cpu/cpu{cpu}/topology/{what}"))
            .ok()
            .map(|s| s.trim().to_string())
    };
    let mut cores = std::collections::BTreeSet::new();
    for &c in cpus {
        cores.insert((read(c, "physical_package_id")?, read(c, "core_id")?));
    }
    Some(cores.len())
}

fn detected_features() -> Vec<String> {
    #[cfg(target_arch = "x86_64")]
    {
        let mut f = Vec::new();
        macro_rules! check {
            ($($name:tt => $kernel:expr),*) => {$(
                if std::arch::is_x86_feature_detected!($name) { f.push($kernel.to_string()); }
            )*};
        }
        check!(
            "sse4.1" => "sse4_1",
            "sse4.2" => "sse4_2",
            "avx" => "avx",
            "avx2" => "avx2",
            "fma" => "fma",
            "f16c" => "f16c",
            "avx512f" => "avx512f",
            "avx512bw" => "avx512bw",
            "avx512vl" => "avx512vl",
            "avx512vnni" => "avx512_vnni",
            "avx512bf16" => "avx512_bf16"
        );
        f
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        Vec::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cpu_lists_parse_as_the_kernel_writes_them() {
        assert_eq!(cpu_list("0-3,8,10-11"), Some(vec![0, 1, 2, 3, 8, 10, 11]));
        assert_eq!(cpu_list("5"), Some(vec![5]));
        for bad in ["", "a", "3-1", "1-", "0-99999999"] {
            assert_eq!(cpu_list(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn default_threads_stay_within_what_the_process_may_use() {
        let available = std::thread::available_parallelism().unwrap().get();
        let n = default_threads();
        assert!(
            n >= available.min(2) && n <= available,
            "{n} of {available}"
        );
    }

    #[test]
    fn classes_follow_the_report() {
        assert_eq!(class_of(&["avx2", "fma", "amx_tile"]), Class::Amx);
        assert_eq!(class_of(&["avx2", "avx512f", "avx512_bf16"]), Class::Avx512);
        assert_eq!(class_of(&["avx2", "fma"]), Class::Avx2);
        assert_eq!(class_of(&["sse4_2"]), Class::Other);
        assert_eq!(class_of::<&str>(&[]), Class::Other);
    }

    #[test]
    fn kernels_name_what_multiplies() {
        assert_eq!(
            kernels_of(&["avx2", "avx512f", "amx_int8", "amx_bf16", "avx512_bf16"]),
            "int8 on AMX tiles, bf16 on AMX tiles"
        );
        assert_eq!(
            kernels_of(&["avx2", "avx512f", "avx512_vnni", "avx512_bf16"]),
            "int8 on VNNI, bf16 on AVX512-BF16"
        );
        assert_eq!(
            kernels_of(&["avx2", "avx512f"]),
            "int8 on AVX2 without VNNI, bf16 emulated (OpenVINO bf16 refused without --allow-emulated-bf16)"
        );
    }

    #[test]
    fn an_int8_recipe_from_other_kernels_is_noted() {
        let here = int8_kernels();
        let other = if here == "avx2" { "vnni" } else { "avx2" };
        let note = int8_recipe_note(&serde_json::json!({"int8_chosen_on": other})).unwrap();
        assert!(
            note.contains(int8_words(other)) && note.contains("--recipe auto"),
            "{note}"
        );
        assert!(int8_recipe_note(&serde_json::json!({"int8_chosen_on": here})).is_none());
        assert!(int8_recipe_note(&serde_json::json!({"checkpoint": "random:0"})).is_none());
        assert_eq!(int8_kernels_of(&["avx2", "avx512f", "avx512_vnni"]), "vnni");
        assert_eq!(int8_kernels_of(&["avx2", "avx_vnni"]), "vnni");
        assert_eq!(int8_kernels_of(&["avx2", "amx_int8"]), "amx");
        assert_eq!(int8_kernels_of(&["sse4_2"]), "other");
    }

    #[test]
    fn this_cpu_is_described_by_its_own_flags() {
        let i = info();
        assert_eq!(i.class, class_of(flags()).key());
        for f in &i.flags {
            assert!(flags().iter().any(|x| x == f), "{f}");
        }
        let line = describe();
        assert!(line.starts_with(class().title()), "{line}");
        assert!(line.ends_with(&kernels_of(flags())), "{line}");
    }
}
