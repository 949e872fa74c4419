//! Writes every target's seeds as a libFuzzer corpus: `DIR/TARGET/seed-N`.
//! Usage: cargo run -p pepper-fuzz-checks --example write_seeds -- fuzz/corpus

fn main() -> std::io::Result<()> {
    let dir = std::env::args().nth(1).unwrap_or_else(|| "fuzz/corpus".into());
    for t in pepper_fuzz_checks::TARGETS {
        let d = std::path::Path::new(&dir).join(t.name);
        std::fs::create_dir_all(&d)?;
        let seeds = pepper_fuzz_checks::seeds::seeds(t.name);
        for (i, s) in seeds.iter().enumerate() {
            std::fs::write(d.join(format!("seed-{i}")), s)?;
        }
        println!("{}: {} seeds in {}", t.name, seeds.len(), d.display());
    }
    Ok(())
}
