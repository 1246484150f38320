//! The AFL++ harness: `biequi-fuzz TARGET` runs one target on inputs from AFL (persistent mode);
//! `biequi-fuzz seeds TARGET DIR` writes the target's seed inputs into DIR. Run through `scripts/fuzz`.

mod plyrs;
mod targets;

#[global_allocator]
static ALLOC: targets::TrackingAlloc = targets::TrackingAlloc;

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = || -> ! {
        let names: Vec<&str> = targets::TARGETS
            .iter()
            .chain([&plyrs::TARGET])
            .map(|t| t.name)
            .collect();
        eprintln!(
            "usage: biequi-fuzz TARGET | biequi-fuzz seeds TARGET DIR   (TARGET: {})",
            names.join(", ")
        );
        std::process::exit(2)
    };
    match args.iter().map(String::as_str).collect::<Vec<_>>().as_slice() {
        ["seeds", name, dir] => {
            let target = find(name).unwrap_or_else(|| usage());
            std::fs::create_dir_all(dir).expect("seed folder");
            for (file, bytes) in (target.seeds)() {
                std::fs::write(std::path::Path::new(dir).join(file), bytes).expect("seed file");
            }
        }
        ["plyrs"] => afl::fuzz!(|data: &[u8]| (plyrs::TARGET.check)(data)),
        [name] => {
            let target = targets::target(name).unwrap_or_else(|| usage());
            afl::fuzz!(|data: &[u8]| targets::run_bounded(target, data));
        }
        _ => usage(),
    }
}

/// A target of `targets.rs`, or `plyrs` (the third-party reader, outside the replayed set).
fn find(name: &str) -> Option<&'static targets::Target> {
    if name == plyrs::TARGET.name {
        return Some(&plyrs::TARGET);
    }
    targets::target(name)
}
