//! `grainflow-sim`: check and run DEM scenes (see [`grainflow_sim::cli`]).

fn main() {
    grainflow_sim::cli::init_logging();
    grainflow_sim::cli::main_with(std::env::args_os())
}
