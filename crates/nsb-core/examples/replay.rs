//! Replays a sequence of controller inputs through `nsb_core::Controller` and prints each
//! step's torque: the Rust side of the Python binding's equality test, and a handy way to
//! re-run a recorded input sequence without Python.
//!
//! ```text
//! cargo run --release --example replay -- [--variant bypass|constant] [--books paper|sampled] \
//!     [--tank-share paper|implicit] [--envelope robot|off|reduced] [--code-path portable|x86-64-v3] \
//!     < inputs.txt
//! ```
//!
//! Each input line holds 14 or 20 whitespace-separated numbers: `q` (7), `dq` (7) and
//! optionally a measured wrench (6). Each output line holds the 7 torques in Rust's
//! shortest round-trip float format, or `error: ...` for a rejected step.

use std::io::{self, BufRead, Write};

use nsb_core::{Controller, Params, Variant};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let variant = match args.iter().position(|a| a == "--variant").and_then(|i| args.get(i + 1)) {
        None => Variant::Bypass,
        Some(name) => Variant::from_name(name).ok_or_else(|| format!("unknown variant {name:?}"))?,
    };
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../assets/panda/panda.urdf");
    let model = nsb_core::urdf::model_from_urdf_file(path, nsb_core::urdf::PANDA_TCP)?;
    let books = match args.iter().position(|a| a == "--books").and_then(|i| args.get(i + 1)) {
        None => nsb_core::books::BookKeeping::Paper,
        Some(name) => nsb_core::books::BookKeeping::from_name(name).ok_or(format!("unknown books {name:?}"))?,
    };
    let tank_share = match args.iter().position(|a| a == "--tank-share").and_then(|i| args.get(i + 1)) {
        None => nsb_core::books::TankShare::Paper,
        Some(name) => nsb_core::books::TankShare::from_name(name).ok_or(format!("unknown tank share {name:?}"))?,
    };
    let envelope = match args.iter().position(|a| a == "--envelope").and_then(|i| args.get(i + 1)) {
        None => Params::default().envelope,
        Some(name) => nsb_core::envelope::Envelope::from_name(name).ok_or(format!("unknown envelope {name:?}"))?,
    };
    let mut controller = Controller::new(model, Params { books, tank_share, envelope, ..Params::default() }, variant)?;
    // Default: the fastest copy of the step this CPU runs (nsb_core::cpu).
    if let Some(name) = args.iter().position(|a| a == "--code-path").and_then(|i| args.get(i + 1)) {
        let path = nsb_core::CodePath::from_name(name).ok_or(format!("unknown code path {name:?}"))?;
        controller.set_code_path(path)?;
    }
    let stdout = io::stdout();
    let mut out = stdout.lock();
    for line in io::stdin().lock().lines() {
        let values: Vec<f64> = line?.split_whitespace().map(str::parse).collect::<Result<_, _>>()?;
        let result = match values.len() {
            14 => controller.step(&values[..7], &values[7..14]),
            20 => controller.step_with_wrench(&values[..7], &values[7..14], &values[14..20]),
            n => return Err(format!("expected 14 or 20 numbers per line, got {n}").into()),
        };
        match result {
            Ok(report) => {
                let torques: Vec<String> = report.torque.iter().map(|t| format!("{t:?}")).collect();
                writeln!(out, "{}", torques.join(" "))?;
            }
            Err(e) => writeln!(out, "error: {e}")?,
        }
    }
    Ok(())
}
