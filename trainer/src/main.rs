//! The `swarmpilot` command-line tool.

// Training allocates many small tensors per step: mimalloc is 20–35 %
// faster than the system allocator here.
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    // candle's CPU kernels size their thread pool from RAYON_NUM_THREADS;
    // the networks are small, and one thread beats two on a small machine.
    // The simulator has its own pool (`env_threads`). A user's setting wins.
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", "1");
    }
    swarmpilot_trainer::cli::main()
}
