//! Embeds `models/biequi-small.safetensors` (repository root) as the default model when the file exists.
//! Without it the build still succeeds and `--weights FILE` becomes required (the binary says so).

// The logic is shared with the Python package, whose crate must hold it (see the file).
include!("../biequi-py/embed_weights.rs");

fn main() {
    embed_default_weights();
}
