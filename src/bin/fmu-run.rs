//! `fmu-run`: a minimal FMI 2.0 co-simulation host. Unpacks an FMU to a temporary directory,
//! checks that its binary exports all 34 fmi2 functions and that every named variable exists,
//! instantiates, initialises, steps with inputs applied at the left end of each step, and prints
//! the outputs as CSV on stdout. Any FMI status worse than fmi2Warning (including fmi2Discard)
//! ends the run with a non-zero exit code and the FMU's logged messages on stderr.
//!
//! ```text
//! fmu-run fmu/Homeostat.fmu --param model=neo-hookean --ramp 'F[1,1]=1:1.2' --stop-time 1 --step 0.1
//! ```

use std::io::Write;
use std::path::PathBuf;
use std::sync::{Arc, Mutex};

use anyhow::{anyhow, bail, Context, Result};
use clap::Parser;
use homeostat::host::description::BaseType;
use homeostat::host::{Fmu, ModelDescription, ScalarVariable, UnpackLimits};

/// Run an FMI 2.0 co-simulation FMU and print its outputs as CSV.
#[derive(Parser, Debug)]
#[command(name = "fmu-run", version, about)]
struct Args {
    /// The .fmu file.
    fmu: PathBuf,
    /// Set a parameter (or an input's initial value): NAME=VALUE. Repeatable.
    #[arg(long = "param", value_name = "NAME=VALUE")]
    params: Vec<String>,
    /// Input table: CSV with a header `time,NAME,...`; linear interpolation in time, held
    /// constant outside the table; values applied at the left end of each step.
    #[arg(long, conflicts_with = "ramp")]
    input: Option<PathBuf>,
    /// Linear ramp of an input over [start, stop]: NAME=FROM:TO. Repeatable.
    #[arg(long, value_name = "NAME=FROM:TO")]
    ramp: Vec<String>,
    /// Start time, s [default: the FMU's DefaultExperiment or 0].
    #[arg(long)]
    start_time: Option<f64>,
    /// Stop time, s [default: the FMU's DefaultExperiment or 1].
    #[arg(long)]
    stop_time: Option<f64>,
    /// Communication step, s [default: the FMU's DefaultExperiment or (stop - start)/100].
    #[arg(long)]
    step: Option<f64>,
    /// Comma-separated outputs to print, e.g. `P[1,1],sigma[2,2]` (commas inside brackets
    /// belong to the name); repeatable [default: all outputs].
    #[arg(long)]
    output: Vec<String>,
    /// Turn on the FMU's debug logging (messages go to stderr).
    #[arg(long)]
    log: bool,
    /// Refuse an FMU whose files unpack to more than this many bytes (a zip bomb).
    #[arg(long, value_name = "BYTES", default_value_t = UnpackLimits::default().max_total_bytes)]
    max_unpacked_bytes: u64,
    /// Refuse an archive entry over 1 MiB that expands more than this many times (a zip bomb).
    #[arg(long, value_name = "RATIO", default_value_t = UnpackLimits::default().max_ratio)]
    max_unpack_ratio: f64,
}

enum Inputs {
    None,
    Table {
        vrs: Vec<u32>,
        times: Vec<f64>,
        rows: Vec<Vec<f64>>,
    },
    Ramps(Vec<(u32, f64, f64)>),
}

/// Splits at commas outside brackets: `P[1,1],P[2,2]` → [`P[1,1]`, `P[2,2]`].
fn split_names(list: &str) -> Vec<String> {
    let (mut out, mut cur, mut depth) = (Vec::new(), String::new(), 0i32);
    for ch in list.chars() {
        match ch {
            '[' => depth += 1,
            ']' => depth -= 1,
            ',' if depth == 0 => {
                out.push(std::mem::take(&mut cur));
                continue;
            }
            _ => {}
        }
        cur.push(ch);
    }
    out.push(cur);
    out.into_iter()
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect()
}

fn variable<'a>(md: &'a ModelDescription, name: &str) -> Result<&'a ScalarVariable> {
    md.variable(name)
        .ok_or_else(|| anyhow!("the FMU has no variable named {name:?}"))
}

fn real_input(md: &ModelDescription, name: &str) -> Result<u32> {
    let v = variable(md, name)?;
    if v.causality() != "input" || v.base_type() != Some(BaseType::Real) {
        bail!("{name} is not a Real input (causality {})", v.causality());
    }
    Ok(v.value_reference)
}

/// Reads the `--input` table: bounded in size, every value finite, the times strictly
/// increasing; an error names the file, the line and the column.
fn read_table(md: &ModelDescription, path: &std::path::Path) -> Result<Inputs> {
    let file = path.display();
    let text = homeostat::text_input::read_to_string_limited(
        path,
        homeostat::text_input::MAX_TEXT_INPUT_BYTES,
        "input tables",
    )
    .with_context(|| format!("reading {file}"))?;
    // (1-based line number, line), blank and comment lines skipped.
    let mut lines = text
        .lines()
        .enumerate()
        .map(|(k, l)| (k + 1, l))
        .filter(|(_, l)| !l.trim().is_empty() && !l.starts_with('#'));
    // Names like F[1,1] contain commas: split outside brackets (quotes are optional).
    let (_, first) = lines.next().ok_or_else(|| anyhow!("{file} is empty"))?;
    let header: Vec<String> = split_names(first)
        .into_iter()
        .map(|s| s.trim_matches('"').to_string())
        .collect();
    if header.first().map(String::as_str) != Some("time") {
        bail!("the first column of {file} must be `time`");
    }
    let vrs = header[1..]
        .iter()
        .map(|n| real_input(md, n))
        .collect::<Result<Vec<_>>>()?;
    let (mut times, mut rows) = (Vec::new(), Vec::new());
    for (line_no, line) in lines {
        let mut vals = Vec::with_capacity(header.len());
        for (col, cell) in line.split(',').enumerate() {
            let at = || {
                format!(
                    "{file}:{line_no}, column {} ({})",
                    col + 1,
                    header.get(col).map_or("beyond the header", String::as_str)
                )
            };
            let v = cell
                .trim()
                .parse::<f64>()
                .with_context(|| format!("{}: {:?} is not a number", at(), cell.trim()))?;
            if !v.is_finite() {
                bail!("{}: {v} is not a finite number", at());
            }
            vals.push(v);
        }
        if vals.len() != header.len() {
            bail!(
                "{file}:{line_no} has {} columns, the header {}",
                vals.len(),
                header.len()
            );
        }
        if let Some(&last) = times.last() {
            if !(vals[0] > last) {
                bail!(
                    "{file}:{line_no}, column 1 (time): times must increase, {} follows {last}",
                    vals[0]
                );
            }
        }
        times.push(vals[0]);
        rows.push(vals[1..].to_vec());
    }
    if times.is_empty() {
        bail!("{file} has no data rows");
    }
    Ok(Inputs::Table { vrs, times, rows })
}

impl Inputs {
    fn at(&self, t: f64, start: f64, stop: f64) -> (Vec<u32>, Vec<f64>) {
        match self {
            Inputs::None => (vec![], vec![]),
            Inputs::Ramps(r) => {
                let s = if stop > start {
                    ((t - start) / (stop - start)).clamp(0.0, 1.0)
                } else {
                    1.0
                };
                (
                    r.iter().map(|x| x.0).collect(),
                    r.iter().map(|&(_, a, b)| a + s * (b - a)).collect(),
                )
            }
            Inputs::Table { vrs, times, rows } => {
                let k = times.partition_point(|&x| x <= t);
                let vals = if k == 0 {
                    rows[0].clone()
                } else if k == times.len() {
                    rows[k - 1].clone()
                } else {
                    let (t0, t1) = (times[k - 1], times[k]);
                    let s = if t1 > t0 { (t - t0) / (t1 - t0) } else { 1.0 };
                    rows[k - 1]
                        .iter()
                        .zip(&rows[k])
                        .map(|(a, b)| a + s * (b - a))
                        .collect()
                };
                (vrs.clone(), vals)
            }
        }
    }
}

/// Communication steps one run may ask for: beyond this (`--stop-time 1e300`, `--step 1e-300`)
/// the request is a mistake that would run for ever without a word.
const MAX_COMMUNICATION_STEPS: f64 = 1e7;

fn main() {
    let args = Args::parse();
    if let Err(e) = run(args) {
        // One line on stderr, the causes chained; never a stack backtrace (`{:?}` of an anyhow
        // error prints one when RUST_BACKTRACE is set, and these are user errors).
        eprintln!("fmu-run: {e:#}");
        std::process::exit(1);
    }
}

fn run(args: Args) -> Result<()> {
    // Ctrl-C removes the unpacked FMU (a 7 MB temporary directory) before exiting; an error or a
    // panic removes it when `fmu` is dropped. SIGKILL cannot be caught: the next `Fmu::open`
    // removes directories of processes that no longer exist.
    let unpacked: Arc<Mutex<Option<PathBuf>>> = Arc::default();
    {
        let unpacked = unpacked.clone();
        ctrlc::set_handler(move || {
            if let Some(dir) = unpacked.lock().ok().and_then(|d| d.clone()) {
                let _ = std::fs::remove_dir_all(dir);
            }
            eprintln!("fmu-run: interrupted");
            std::process::exit(130);
        })
        .context("installing the Ctrl-C handler")?;
    }
    let limits = UnpackLimits {
        max_total_bytes: args.max_unpacked_bytes,
        max_ratio: args.max_unpack_ratio,
    };
    let fmu = Fmu::open_with_limits(&args.fmu, &limits, |dir| {
        if let Ok(mut d) = unpacked.lock() {
            *d = Some(dir.to_path_buf());
        }
    })
    .with_context(|| format!("opening {}", args.fmu.display()))?;
    let md = &fmu.description;

    // Parameters, checked against the description before anything is instantiated.
    let mut settings = Vec::new();
    for p in &args.params {
        let (name, value) = p
            .split_once('=')
            .ok_or_else(|| anyhow!("--param {p:?}: expected NAME=VALUE"))?;
        let v = variable(md, name.trim())?;
        if !matches!(v.causality(), "parameter" | "input") {
            bail!("--param {name}: causality {} cannot be set", v.causality());
        }
        settings.push((v, value.to_string()));
    }
    let inputs = if let Some(path) = &args.input {
        read_table(md, path)?
    } else if !args.ramp.is_empty() {
        let mut r = Vec::new();
        for spec in &args.ramp {
            let (name, range) = spec
                .split_once('=')
                .ok_or_else(|| anyhow!("--ramp {spec:?}: expected NAME=FROM:TO"))?;
            let (a, b) = range
                .split_once(':')
                .ok_or_else(|| anyhow!("--ramp {spec:?}: expected FROM:TO"))?;
            let end = |x: &str| -> Result<f64> {
                match x.trim().parse::<f64>() {
                    Ok(v) if v.is_finite() => Ok(v),
                    Ok(v) => bail!("--ramp {spec:?}: {v} is not a finite number"),
                    Err(e) => bail!("--ramp {spec:?}: {:?} is not a number ({e})", x.trim()),
                }
            };
            r.push((real_input(md, name.trim())?, end(a)?, end(b)?));
        }
        Inputs::Ramps(r)
    } else {
        Inputs::None
    };
    let outputs: Vec<&ScalarVariable> = if args.output.is_empty() {
        md.with_causality("output").collect()
    } else {
        args.output
            .iter()
            .flat_map(|l| split_names(l))
            .map(|n| variable(md, &n))
            .collect::<Result<_>>()?
    };
    for o in &outputs {
        if !matches!(o.base_type(), Some(BaseType::Real | BaseType::Integer)) {
            bail!("output {} is not Real or Integer", o.name);
        }
    }
    let de = md.default_experiment.as_ref();
    let start = args
        .start_time
        .or(de.and_then(|d| d.start_time))
        .unwrap_or(0.0);
    let stop = args
        .stop_time
        .or(de.and_then(|d| d.stop_time))
        .unwrap_or(1.0);
    let step = args
        .step
        .or(de.and_then(|d| d.step_size))
        .unwrap_or((stop - start) / 100.0);
    if !(start.is_finite() && stop.is_finite() && stop > start && step > 0.0) {
        bail!("need finite start and stop times, stop > start and step > 0 (got {start}, {stop}, {step})");
    }
    let steps = ((stop - start) / step - 1e-9).ceil().max(1.0);
    if !(steps <= MAX_COMMUNICATION_STEPS) {
        let n = |x: f64| {
            if x == 0.0 || (1e-4..1e9).contains(&x.abs()) {
                format!("{x}")
            } else {
                format!("{x:e}")
            }
        };
        bail!(
            "--stop-time {} with --step {} from {} asks for {steps:.3e} communication steps; \
             at most {MAX_COMMUNICATION_STEPS:.0e} are allowed (raise --step or lower --stop-time)",
            n(stop),
            n(step),
            n(start)
        );
    }

    let mut slave = fmu.instantiate("fmu-run", args.log)?;
    slave.setup_experiment(start, Some(stop))?;
    for (v, value) in &settings {
        let vr = [v.value_reference];
        let bad = |e: &dyn std::fmt::Display| anyhow!("--param {}={value}: {e}", v.name);
        match v.base_type() {
            Some(BaseType::Real) => {
                slave.set_real(&vr, &[value.trim().parse::<f64>().map_err(|e| bad(&e))?])?
            }
            Some(BaseType::Integer) => {
                slave.set_integer(&vr, &[value.trim().parse::<i32>().map_err(|e| bad(&e))?])?
            }
            Some(BaseType::Boolean) => {
                let b = match value.trim() {
                    "true" | "1" => true,
                    "false" | "0" => false,
                    other => return Err(bad(&format!("{other:?} is not a boolean"))),
                };
                slave.set_boolean(&vr, &[b])?
            }
            Some(BaseType::String) => slave.set_string(&vr, &[value.as_str()])?,
            None => bail!("{} has no type", v.name),
        };
    }
    slave.enter_initialization_mode()?;
    let (vrs, vals) = inputs.at(start, start, stop);
    slave.set_real(&vrs, &vals)?;
    slave.exit_initialization_mode()?;

    let real_vrs: Vec<u32> = outputs
        .iter()
        .filter(|o| o.base_type() == Some(BaseType::Real))
        .map(|o| o.value_reference)
        .collect();
    let int_vrs: Vec<u32> = outputs
        .iter()
        .filter(|o| o.base_type() == Some(BaseType::Integer))
        .map(|o| o.value_reference)
        .collect();
    let stdout = std::io::stdout();
    let mut out = std::io::BufWriter::new(stdout.lock());
    let header: Vec<&str> = std::iter::once("time")
        .chain(outputs.iter().map(|o| o.name.as_str()))
        .collect();
    writeln!(out, "{}", header.join(","))?;
    let row = |slave: &mut homeostat::host::Slave, t: f64, out: &mut dyn Write| -> Result<()> {
        let r = slave.get_real(&real_vrs)?;
        let i = slave.get_integer(&int_vrs)?;
        let (mut ri, mut ii) = (r.iter(), i.iter());
        let mut cells = vec![format!("{t}")];
        for o in &outputs {
            cells.push(match o.base_type() {
                Some(BaseType::Real) => format!("{}", ri.next().expect("one per real output")),
                _ => format!("{}", ii.next().expect("one per integer output")),
            });
        }
        writeln!(out, "{}", cells.join(","))?;
        Ok(())
    };
    row(&mut slave, start, &mut out)?;
    let n = steps as u64;
    for k in 0..n {
        let t = start + k as f64 * step;
        let h = if k + 1 == n { stop - t } else { step };
        let (vrs, vals) = inputs.at(t, start, stop);
        slave.set_real(&vrs, &vals)?;
        slave.do_step(t, h)?;
        row(&mut slave, t + h, &mut out)?;
    }
    out.flush()?;
    slave.terminate()?;
    for rec in slave.take_log() {
        if rec.status >= 1 && !args.log {
            eprintln!("{}: {}", rec.category, rec.message);
        }
    }
    Ok(())
}
