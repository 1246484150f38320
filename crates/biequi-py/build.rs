//! Embeds `models/biequi-small.safetensors` (repository root) as the default model when the file exists.
//! Without it the build still succeeds and `Registrar(weights=...)` becomes required (the error says so).

include!("embed_weights.rs");

fn main() {
    embed_default_weights();
}
