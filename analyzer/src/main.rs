//! `grainflow-analyze`: attach to a running simulator and analyse its frames
//! (see `grainflow_analyzer::cli`).

fn main() {
    grainflow_analyzer::cli::main_with(std::env::args_os())
}
