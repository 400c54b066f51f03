//! What a changing set of couplings costs: the verification effect `tether` (a spring that binds
//! and unbinds at constant rates, across a periodic face), or the fiber–fiber `crosslinkers`
//! (k_on = k_off,0 = the rate), on a generated network under a slow uniaxial strain ramp in water. Per step: wall time; over the run: how often the sparsity
//! pattern was rebuilt, what a rebuild costs (pattern + symbolic analysis) against one numeric
//! factorisation of the same matrix, and the same run without the effect for reference.
//!
//! `cargo run --release --example effects_bench -- [--edges 40,100] [--steps 40] [--rate 0.5]
//! [--effect tether|crosslinkers]`

use std::time::Instant;

use homeostat::model::RveGeometry;
use homeostat::network::{self, GeneratorConfig};
use homeostat::scene::Scene;
use homeostat::simulation::Simulation;

fn arg<T: std::str::FromStr>(args: &[String], name: &str, default: T) -> T {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn scene(effect: Option<&str>, steps: usize, rate: f64) -> anyhow::Result<Scene> {
    let tether = match effect {
        Some("tether") => format!("[effects.tether]\nstiffness = 40.0\nrest_fraction = 0.9\nbinding_rate = {rate}\nunbinding_rate = {rate}\n"),
        Some(name) => format!("[effects.{name}]\nbinding_rate = {rate}\nunbinding_rate = {rate}\n"),
        None => String::new(),
    };
    let text = format!(
        "[effects.drag]\nviscosity = 6.9e-4\n{tether}[protocol]\nkind = \"uniaxial_strain\"\naxis = 3\nstrain = {}\nduration = {steps}.0\n[solver]\ntime_step = 1.0\n",
        0.002 * steps as f64
    );
    Ok(Scene::from_toml_str(&text, "effects_bench.toml")?)
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let edges: Vec<f64> = arg(&args, "--edges", "40,100".to_string())
        .split(',')
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    let steps: usize = arg(&args, "--steps", 40);
    let rate: f64 = arg(&args, "--rate", 0.5);
    let effect: String = arg(&args, "--effect", "tether".to_string());
    println!("| edge (µm) | nodes | effect | median step (s) | pattern rebuilds | rebuild: pattern + analysis (s) | one numeric factorisation (s) | rebuild / factorisation |");
    println!("|---|---|---|---|---|---|---|---|");
    for edge in edges {
        let net = network::generate(&GeneratorConfig::cube(1.5, edge, 1), None)?.0;
        let g = RveGeometry::from_network(&net);
        for with in [None, Some(effect.as_str())] {
            let mut sim = Simulation::new(scene(with, steps, rate)?, &g)?;
            let mut wall = Vec::new();
            while !sim.finished() {
                let t = Instant::now();
                sim.step()?;
                wall.push(t.elapsed().as_secs_f64());
            }
            let w = sim.solver.rve.workspace_counters();
            let lin = sim.solver.linear_solver_counters();
            let per_analysis = lin.analyze_seconds / lin.analyze_count.max(1) as f64;
            let per_rebuild = if w.pattern_rebuilds > 0 {
                w.pattern_seconds / w.pattern_rebuilds as f64 + per_analysis
            } else {
                0.0
            };
            let per_factor = lin.factor_seconds / lin.factor_count.max(1) as f64;
            println!(
                "| {edge} | {} | {} | {:.3} | {} of {} steps | {:.4} | {:.4} | {:.2} |",
                sim.solver.rve.num_nodes(),
                with.map_or("none".into(), |e| format!("{e} (rates {rate}/s)")),
                median(wall),
                w.pattern_rebuilds,
                steps,
                per_rebuild,
                per_factor,
                if per_factor > 0.0 {
                    per_rebuild / per_factor
                } else {
                    0.0
                }
            );
        }
    }
    Ok(())
}
