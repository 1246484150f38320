//! With the cargo feature `embedded-model`: embeds `models/biequi-small.safetensors` (repository root, two
//! folders above this crate) when the file exists, for [`Registrar::embedded`]. Without the file the build
//! still succeeds and `Registrar::embedded()` returns `WeightsError::NotEmbedded`.
//!
//! `BIEQUI_EMBED_WEIGHTS=FILE` embeds another file; `BIEQUI_EMBED_WEIGHTS=` (empty) embeds nothing.
//! Sets cfg `biequi_embedded_weights` and the env vars `BIEQUI_EMBEDDED_WEIGHTS_PATH` / `_NAME`.

fn main() {
    println!("cargo::rustc-check-cfg=cfg(biequi_embedded_weights)");
    if std::env::var_os("CARGO_FEATURE_EMBEDDED_MODEL").is_none() {
        return;
    }
    let root = std::path::PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").unwrap()).join("../..");
    let file = root.join("models/biequi-small.safetensors");
    println!("cargo::rerun-if-changed={}", root.join("models").display());
    println!("cargo::rerun-if-changed={}", file.display());
    println!("cargo::rerun-if-env-changed=BIEQUI_EMBED_WEIGHTS");
    let chosen = match std::env::var_os("BIEQUI_EMBED_WEIGHTS") {
        Some(v) if v.is_empty() => None,
        Some(v) => Some(std::path::PathBuf::from(v)),
        None => file.is_file().then_some(file),
    };
    if let Some(f) = chosen {
        let f = f
            .canonicalize()
            .unwrap_or_else(|e| panic!("BIEQUI_EMBED_WEIGHTS {}: {e}", f.display()));
        println!("cargo::rerun-if-changed={}", f.display());
        println!("cargo::rustc-cfg=biequi_embedded_weights");
        println!("cargo::rustc-env=BIEQUI_EMBEDDED_WEIGHTS_PATH={}", f.display());
        println!(
            "cargo::rustc-env=BIEQUI_EMBEDDED_WEIGHTS_NAME={}",
            f.file_name().unwrap().to_string_lossy()
        );
    }
}
