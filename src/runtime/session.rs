//! One ONNX Runtime session: the project's options, the execution provider, and how the graph
//! file is treated (optimised, optimised and saved, or already optimised).

use std::path::Path;

use ort::environment::Environment;
use ort::ep::{self, ArbitrarilyConfigurableExecutionProvider, ExecutionProvider};
use ort::session::Session;
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};

use super::graph_cache::{self, CacheLocation, CachedGraph};
use super::library::{OPENVINO_LIB, version};
use crate::{Error, Result};

/// Where ONNX Runtime runs a graph, from its manifest entry (`provider` and `precision`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Provider {
    /// ONNX Runtime's own CPU kernels, at the precision stored in the file.
    Cpu,
    /// The OpenVINO execution provider on the CPU; `bf16` lowers the products to AMX-BF16.
    OpenVino { bf16: bool },
}

/// How sessions are configured; one place for every knob.
#[derive(Clone, Debug)]
pub struct SessionOptions {
    /// Threads inside one operator (default 2: the target machine's cores).
    pub intra_threads: usize,
    /// Threads across independent operators (default 1: the graphs are sequential).
    pub inter_threads: usize,
    pub optimization: Optimization,
    /// Let idle intra-op threads spin before they sleep (ONNX Runtime's default; off here). Each
    /// of the four sessions has its own pool, so threads left spinning after one graph take the
    /// cores from the next: on the tiny model (graphs of milliseconds, 96×64 frames, 2 cores) a
    /// stream ran 13.7 and 14.1 ms per frame with spinning against 5.4 and 6.0 without, in
    /// interleaved runs. On the full model, whose graphs run for seconds, it changed nothing
    /// (17.34 s against 17.54 s per window, p = 0.37).
    pub spinning: bool,
    /// Run a graph exported for OpenVINO at bf16 on a CPU without native bf16 instructions.
    /// OpenVINO honours the bf16 hint there by emulating it, tens of times slower than
    /// fp32, so by default such a graph is refused with an error that says so (see
    /// [`crate::runtime::cpu::native_bf16`]).
    pub allow_emulated_bf16: bool,
    /// When the four sessions are built at once rather than one after another.
    pub parallel_open: ParallelOpen,
    /// Hash the model's files against the manifest while the sessions build (default), rather
    /// than before; a mismatch fails the open either way.
    pub hash_while_building: bool,
    /// Where graphs optimised once and the digests of verified files are kept
    /// ([`crate::runtime::graph_cache`]).
    pub cache: CacheLocation,
    /// What the cache keeps of an optimised graph.
    pub cached_graph: CachedGraph,
    /// Let OpenVINO keep the graphs it compiled in the cache folder and import them at a later
    /// open (off by default). On the full model it cost more than it saved on both CPUs with
    /// bf16 measured: a later open took 24.8 s importing against 17.2 s compiling on a Zen 5
    /// EPYC, 15.4-16.8 s against 7.9-12.7 s on a Zen 4 one (weights beside the graphs), and the
    /// cache held 2.9 GB. OpenVINO hashes the whole graph, weights included, to find an entry,
    /// then reads a compiled graph as large as the weights.
    pub openvino_cache: bool,
}

/// When [`SessionOptions::parallel_open`] builds the sessions at once: on as many threads as
/// there are cores, largest graph first.
///
/// Builds from the exported graphs copy every weight out of the protobuf and allocate as much
/// again; two of them at once on 2 cores fought over memory and the kernel's page faults and
/// took longer than one after another (full fp32 model, AVX2 AMD EPYC: 20.2 s against 17.8 s,
/// medians of 5 interleaved opens). Builds from the cache of optimised graphs map their weights
/// and mostly compute, and gain from running at once; so do OpenVINO's builds of graphs whose
/// weights are in a data file beside them (full model, Zen 4 EPYC: 4.9-5.5 s at once against
/// 6.8-8.9 s one after another in 3 interleaved rounds, the same 6.5 GB peak), and the builds
/// of a first open that save each optimised graph to the cache, which spend about half their
/// time writing it (full fp32 model, Zen 4 EPYC: 17.5-23.2 s at once against 28.4-33.0 s, peak
/// 4.3-5.1 against 2.4-2.7 GiB, 5 interleaved rounds; not measured on an AVX2 CPU;
/// `examples/open_time.rs`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum ParallelOpen {
    /// One after another.
    Never,
    /// At once when every graph is opened from the cache, saved to it, or maps its weights
    /// ([`crate::model::contract::GraphEntry::maps_its_weights`]), else one after another.
    #[default]
    FromCache,
    /// Always at once.
    Always,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Optimization {
    Disable,
    Basic,
    Extended,
    All,
}

impl Default for SessionOptions {
    fn default() -> Self {
        SessionOptions {
            intra_threads: 2,
            inter_threads: 1,
            optimization: Optimization::All,
            spinning: false,
            allow_emulated_bf16: false,
            parallel_open: ParallelOpen::FromCache,
            hash_while_building: true,
            cache: CacheLocation::Auto,
            cached_graph: CachedGraph::Prepacked,
            openvino_cache: false,
        }
    }
}

/// How a session treats its graph file.
#[derive(Clone, Copy, Debug)]
pub enum Build<'a> {
    /// An exported graph, optimised at [`SessionOptions::optimization`].
    Optimize,
    /// The same, and the optimised graph saved to `to`, its weights beside it in
    /// [`graph_cache::DATA_FILE`] (external data, which ONNX Runtime maps when it loads it);
    /// `prepacked`: with the weights as ONNX Runtime pre-packed them for its kernels too.
    OptimizeAndSave { to: &'a Path, prepacked: bool },
    /// A graph ONNX Runtime already optimised (for this runtime and CPU): optimisation off.
    Optimized,
}

/// Opens one graph file as a session with the project's options, on `provider`, treating the file
/// as `build` says. A provider the loaded library lacks is an error naming the library to load
/// instead, never a silent fallback. An OpenVINO graph is compiled through OpenVINO's own cache of
/// compiled graphs in `openvino_cache` (its `cache_dir`: a later open imports the compiled graph
/// instead of compiling it again; OpenVINO keys an entry by the graph and its settings).
pub fn open_session(
    env: &Environment,
    file: &Path,
    opts: &SessionOptions,
    provider: Provider,
    build: Build<'_>,
    openvino_cache: Option<&Path>,
) -> Result<Session> {
    // The builder's errors carry the builder back; the message is what is kept.
    let err = |e: &dyn std::fmt::Display| Error::Ort {
        graph: file.display().to_string(),
        what: "ONNX Runtime refused it".into(),
        source: ort::Error::new(e.to_string()),
    };
    let level = match (build, opts.optimization) {
        (Build::Optimized, _) | (_, Optimization::Disable) => GraphOptimizationLevel::Disable,
        (_, Optimization::Basic) => GraphOptimizationLevel::Level1,
        (_, Optimization::Extended) => GraphOptimizationLevel::Level2,
        (_, Optimization::All) => GraphOptimizationLevel::All,
    };
    let mut builder = Session::builder(env)
        .map_err(|e| err(&e))?
        .with_intra_threads(opts.intra_threads)
        .map_err(|e| err(&e))?
        .with_inter_threads(opts.inter_threads)
        .map_err(|e| err(&e))?
        .with_optimization_level(level)
        .map_err(|e| err(&e))?
        .with_intra_op_spinning(opts.spinning)
        .map_err(|e| err(&e))?
        .with_inter_op_spinning(opts.spinning)
        .map_err(|e| err(&e))?;
    if let Build::OptimizeAndSave { to, prepacked } = build {
        // Every weight of 1 KiB or more goes to the data file (ONNX Runtime's default size),
        // aligned so that it can be mapped.
        builder = builder
            .with_optimized_model_path(to)
            .map_err(|e| err(&e))?
            .with_config_entry(
                "session.optimized_model_external_initializers_file_name",
                graph_cache::DATA_FILE,
            )
            .map_err(|e| err(&e))?
            .with_config_entry(
                "session.optimized_model_external_initializers_min_size_in_bytes",
                "1024",
            )
            .map_err(|e| err(&e))?
            .with_config_entry(
                "session.save_external_prepacked_constant_initializers",
                if prepacked { "1" } else { "0" },
            )
            .map_err(|e| err(&e))?;
    }
    if let Provider::OpenVino { bf16 } = provider {
        builder = with_openvino(builder, file, opts, bf16, openvino_cache)?;
    }
    builder.commit_from_file(file).map_err(|e| err(&e))
}

fn with_openvino(
    builder: SessionBuilder,
    file: &Path,
    opts: &SessionOptions,
    bf16: bool,
    cache: Option<&Path>,
) -> Result<SessionBuilder> {
    let graph = file.display().to_string();
    let ep = ep::OpenVINO::default();
    if !ep::OpenVINO::is_available().unwrap_or(false) {
        return Err(Error::Graph {
            graph,
            reason: format!(
                "it is exported for the OpenVINO execution provider, which the loaded ONNX Runtime \
                 library ({}) does not have: pass --ort-lib {OPENVINO_LIB} (put there by \
                 `scripts/fetch-onnxruntime.sh openvino`)",
                version()
            ),
        });
    }
    if bf16 && !opts.allow_emulated_bf16 && !crate::runtime::cpu::native_bf16() {
        return Err(Error::Graph {
            graph,
            reason: "it asks OpenVINO for bf16, and this CPU has no bf16 instructions \
                     (AVX512-BF16: every AMX Xeon and AMD Zen 4 or later has them): OpenVINO \
                     would emulate them, tens of times slower than the fp32 export. Use the \
                     fp32 or int8 model directory, or pass --allow-emulated-bf16"
                .into(),
        });
    }
    // OpenVINO takes the CPU plugin's own settings as JSON; its `precision` option offers only
    // FP32/ACCURACY on a CPU, so bf16 is asked for as the plugin's inference precision hint.
    let config = serde_json::json!({"CPU": {
        "INFERENCE_PRECISION_HINT": if bf16 { "bf16" } else { "f32" },
        "INFERENCE_NUM_THREADS": opts.intra_threads.to_string(),
        "PERFORMANCE_HINT": "LATENCY",
    }});
    let mut ep = ep
        .with_device_type("CPU")
        .with_num_threads(opts.intra_threads)
        .with_arbitrary_config("load_config", config);
    if let Some(dir) = cache {
        ep = ep.with_cache_dir(dir.display());
    }
    let ep = ep.build().error_on_failure();
    builder
        .with_execution_providers([ep])
        .map_err(|e| Error::Graph {
            graph,
            reason: format!("the OpenVINO execution provider refused it: {e}"),
        })
}
