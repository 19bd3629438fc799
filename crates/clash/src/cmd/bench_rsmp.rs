//! `clash bench rsmp`: how long RSMP takes per decision step on this CPU, against the same
//! network in PyTorch (`benches/duet_torch.py`) when `python3` has torch. The measuring is
//! `clash_train::rsmp::bench_infer`'s; this prints the table.

use anyhow::Result;
use clash_train::rsmp::bench_infer::{bench_inference, SIZES};

/// Prints the library's reports (the baselines' checks, a planner that did not load).
struct Lines;

impl clash_train::Progress for Lines {
    fn report(&self, line: &str) {
        eprintln!("{line}");
    }
}

pub fn run(iters: usize, json: bool, no_python: bool) -> Result<()> {
    let rows = bench_inference(iters, no_python, &super::bench::run_script, &Lines)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&rows)?);
        return Ok(());
    }
    println!(
        "Sizes: {} tokens, {} candidates, {} visited + {} ghost nodes; one thread pool of {} threads.\n",
        SIZES.0,
        SIZES.1,
        SIZES.2,
        SIZES.3,
        rayon::current_num_threads()
    );
    println!("| what | parameters | median (ms) | p99 (ms) | clash ÷ PyTorch |\n|---|---:|---:|---:|---:|");
    for r in &rows {
        let p = if r.params > 0 {
            format!("{:.2} M", r.params as f64 / 1e6)
        } else {
            "".into()
        };
        let ratio = match (&r.ratio, &r.baseline) {
            (Some(x), Some(b)) if r.id.starts_with("torch") => format!("{b} ÷ this: {x:.2}"),
            (Some(x), Some(b)) => format!("this ÷ {b}: {x:.2}"),
            _ => String::new(),
        };
        println!(
            "| {} | {p} | {:.2} | {:.2} | {ratio} |",
            r.what, r.median_ms, r.p99_ms
        );
    }
    println!("\nclash ÷ PyTorch: clash's median over PyTorch's, both measured in this run on the same weights and inputs (below 1: clash is faster).");
    Ok(())
}
