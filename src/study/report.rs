//! A study's outputs: `study.csv` (a row per value), `study.md` (the Markdown table) and
//! `study.png` (relative error, and scatter over the seeds, against the cost, log–log).

use std::fmt::Write as _;
use std::path::Path;

use super::{Point, Spread, StudyError};
use crate::output::plot::{loglog, LogSeries};

fn io(path: &Path) -> impl Fn(std::io::Error) -> StudyError + '_ {
    move |e| StudyError::Io(format!("{}: {e}", path.display()))
}

/// A number for the CSV: full precision, empty when absent or not finite.
fn num(v: Option<f64>) -> String {
    v.filter(|x| x.is_finite())
        .map_or(String::new(), |x| format!("{x:e}"))
}

/// The CSV header of [`write_csv`].
pub const CSV_HEADER: &str =
    "value,reference,seeds,failed,wall_s,cpu_s,network_s,solve_s,peak_rss_mb,dofs,\
newton_iterations,p_error,tangent_error,e2_error,plateau_error,t90_error,p_scatter,\
tangent_scatter,p_driven_mean_Pa,p_driven_std_Pa,c_driven_mean_Pa,c_driven_std_Pa,e2_mean_Pa,\
e2_std_Pa,plateau_mean_Pa,plateau_std_Pa,t90_mean_s,t90_std_s,residual_error,residual_mean,\
residual_std";

/// Writes one row per value (units in the header; empty cells: not applicable or one seed).
pub fn write_csv(path: &Path, points: &[Point]) -> Result<(), StudyError> {
    let mut s = String::from(CSV_HEADER);
    s.push('\n');
    let sp = |x: &Option<Spread>| format!("{},{}", num(x.map(|v| v.mean)), num(x.map(|v| v.std)));
    for p in points {
        let value = if p.value.contains([',', '"']) {
            format!("\"{}\"", p.value.replace('"', "\"\""))
        } else {
            p.value.clone()
        };
        let _ = writeln!(
            s,
            "{value},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            p.reference,
            p.seeds,
            p.failed,
            num(Some(p.cost_seconds)),
            num(p.cpu_seconds),
            num(Some(p.network_seconds)),
            num(Some(p.solve_seconds)),
            num(p.peak_rss_mb),
            num(Some(p.dofs)),
            num(Some(p.newton_iterations)),
            num(Some(p.p_error)),
            num(Some(p.tangent_error)),
            num(p.e2_error),
            num(p.plateau_error),
            num(p.t90_error),
            num(Some(p.p_scatter)),
            num(Some(p.tangent_scatter)),
            sp(&p.p_driven),
            sp(&p.c_driven),
            sp(&p.e2),
            sp(&p.plateau),
            sp(&p.t90),
            num(p.residual_error),
            sp(&p.residual),
        );
    }
    std::fs::write(path, s).map_err(io(path))
}

/// Three significant digits, `–` when absent.
fn sig(v: Option<f64>) -> String {
    match v.filter(|x| x.is_finite()) {
        None => "–".into(),
        Some(0.0) => "0".into(),
        Some(x) if (1e-2..1e4).contains(&x.abs()) => {
            let digits = (2 - x.abs().log10().floor() as i32).max(0) as usize;
            format!("{x:.digits$}")
        }
        Some(x) => format!("{x:.2e}"),
    }
}

fn pm(x: &Option<Spread>) -> String {
    match x {
        None => "–".into(),
        Some(s) if s.std.is_finite() => format!("{} ± {}", sig(Some(s.mean)), sig(Some(s.std))),
        Some(s) => sig(Some(s.mean)),
    }
}

/// The Markdown table: a row per value, columns only for the quantities the scene has.
pub fn markdown(knob: &str, points: &[Point], driven: Option<(usize, usize)>) -> String {
    let has = |f: &dyn Fn(&Point) -> bool| points.iter().any(f);
    let e2 = has(&|p| p.e2.is_some());
    let cells = has(&|p| p.plateau.is_some());
    let residual = has(&|p| p.residual.is_some());
    let seeds = has(&|p| p.seeds > 1);
    let mem = has(&|p| p.peak_rss_mb.is_some());
    let failures = has(&|p| p.failed > 0);
    let (ij, ijij) = match driven {
        Some((a, b)) => (
            format!("P{}{} (Pa)", a + 1, b + 1),
            format!("C{0}{1}{0}{1} (Pa)", a + 1, b + 1),
        ),
        None => (String::new(), String::new()),
    };
    let mut head = vec![knob.to_string(), "seeds".into()];
    if failures {
        head.push("failed".into());
    }
    head.push("wall (s)".into());
    if mem {
        head.extend(["CPU (s)".into(), "peak RSS (MB)".into()]);
    }
    head.extend(["DOFs".into(), "P error".into(), "dP/dF error".into()]);
    if e2 {
        head.push("E2 error".into());
    }
    if cells {
        head.extend(["plateau error".into(), "t90 error".into()]);
    }
    if residual {
        head.push("residual error (of p_h)".into());
    }
    if seeds {
        head.extend(["P scatter".into(), "dP/dF scatter".into()]);
    }
    if driven.is_some() {
        head.extend([ij, ijij]);
    }
    if e2 {
        head.push("E2 (Pa)".into());
    }
    if cells {
        head.extend(["plateau (Pa)".into(), "t90 (s)".into()]);
    }
    if residual {
        head.push("residual p(end)/p_h".into());
    }
    let mut s = format!("| {} |\n|{}\n", head.join(" | "), "---|".repeat(head.len()));
    for p in points {
        let value = if p.reference {
            format!("{} (reference)", p.value)
        } else {
            p.value.clone()
        };
        let mut row = vec![value, p.seeds.to_string()];
        if failures {
            row.push(p.failed.to_string());
        }
        row.push(sig(Some(p.cost_seconds)));
        if mem {
            row.extend([sig(p.cpu_seconds), sig(p.peak_rss_mb)]);
        }
        row.extend([
            format!("{:.0}", p.dofs),
            sig(Some(p.p_error)),
            sig(Some(p.tangent_error)),
        ]);
        if e2 {
            row.push(sig(p.e2_error));
        }
        if cells {
            row.extend([sig(p.plateau_error), sig(p.t90_error)]);
        }
        if residual {
            row.push(sig(p.residual_error));
        }
        if seeds {
            row.extend([sig(Some(p.p_scatter)), sig(Some(p.tangent_scatter))]);
        }
        if driven.is_some() {
            row.extend([pm(&p.p_driven), pm(&p.c_driven)]);
        }
        if e2 {
            row.push(pm(&p.e2));
        }
        if cells {
            row.extend([pm(&p.plateau), pm(&p.t90)]);
        }
        if residual {
            row.push(pm(&p.residual));
        }
        let _ = writeln!(s, "| {} |", row.join(" | "));
    }
    s
}

/// The log–log plot of every error (and the scatter over the seeds) against the cost — the CPU
/// time of a point when every point has one, else its wall time — each point tagged with its
/// value; the reference (error 0) has no place on it.
pub fn plot(path: &Path, knob: &str, points: &[Point]) -> Result<(), StudyError> {
    type Read = fn(&Point) -> Option<f64>;
    let quantities: [(&str, Read); 8] = [
        ("P error", |p| Some(p.p_error)),
        ("dP/dF error", |p| Some(p.tangent_error)),
        ("E2 error", |p| p.e2_error),
        ("plateau error", |p| p.plateau_error),
        ("t90 error", |p| p.t90_error),
        ("residual fraction error (of p_h)", |p| p.residual_error),
        ("P scatter (seeds)", |p| Some(p.p_scatter)),
        ("dP/dF scatter (seeds)", |p| Some(p.tangent_scatter)),
    ];
    // CPU time when every point has it: on a shared machine the wall time also measures the
    // other users.
    let cpu = points.iter().all(|p| p.cpu_seconds.is_some());
    let cost = |p: &Point| {
        if cpu {
            p.cpu_seconds.unwrap_or(f64::NAN)
        } else {
            p.cost_seconds
        }
    };
    let series: Vec<LogSeries> = quantities
        .iter()
        .filter(|(_, f)| {
            points
                .iter()
                .any(|p| f(p).is_some_and(|v| v > 0.0 && v.is_finite()))
        })
        .map(|(label, f)| {
            let mut pts: Vec<(&Point, f64)> =
                points.iter().filter_map(|p| f(p).map(|v| (p, v))).collect();
            pts.sort_by(|a, b| cost(a.0).total_cmp(&cost(b.0)));
            LogSeries {
                label: (*label).to_string(),
                points: pts.iter().map(|(p, v)| (cost(p), *v)).collect(),
                tags: pts.iter().map(|(p, _)| p.value.clone()).collect(),
            }
        })
        .collect();
    if series.is_empty() {
        // Every error is zero (a single value, or values that do not change the answer).
        return Ok(());
    }
    loglog(
        path,
        &format!("What accuracy costs: {knob}"),
        if cpu {
            "CPU time per point (s, all threads)"
        } else {
            "wall time per point (s)"
        },
        "relative error (against the reference)",
        &series,
    )
    .map_err(|e| StudyError::Io(e.to_string()))
}
