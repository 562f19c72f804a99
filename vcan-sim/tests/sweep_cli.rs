//! The `vcan-sim sweep` command line: grid, JSON shape, files written, determinism and bad
//! values. Runs are cut to 0.3 s (`--duration`) to keep the suite quick.

use serde_json::Value;
use std::process::{Command, Output};

fn sweep(args: &[&str]) -> Output {
    let paper_line = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line.toml");
    Command::new(env!("CARGO_BIN_EXE_vcan-sim"))
        .args(["sweep", "--duration", "0.3", "--scenario"])
        .arg(paper_line)
        .args(args)
        .output()
        .unwrap()
}

fn json_rows(out: &Output) -> Vec<Value> {
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    serde_json::from_slice(&out.stdout).unwrap()
}

const SMALL_GRID: [&str; 10] = [
    "--controller",
    "lookahead,pd-dob",
    "--payload-kg",
    "0,1",
    "--inertia-error",
    "0",
    "--friction-error",
    "0",
    "--encoder-noise",
    "2",
];

#[test]
fn json_has_a_row_per_point_and_controller_with_the_axis_values() {
    let out = sweep(&[&SMALL_GRID[..], &["--json"]].concat());
    let rows = json_rows(&out);
    let plan = String::from_utf8_lossy(&out.stderr);
    assert!(plan.contains("2 grid points") && plan.contains("= 4 runs"), "{plan}");
    let seen: Vec<(f64, &str)> =
        rows.iter().map(|r| (r["payload_kg"].as_f64().unwrap(), r["controller"].as_str().unwrap())).collect();
    assert_eq!(seen, [(0.0, "pd-dob"), (0.0, "lookahead"), (1.0, "pd-dob"), (1.0, "lookahead")]);
    for row in &rows {
        assert_eq!(row["model_inertia_error"], 0.0, "{row}");
        assert_eq!(row["model_friction_error"], 0.0, "{row}");
        assert_eq!(row["dob_bandwidth_rad_s"], serde_json::json!([1200.0, 1200.0]), "the scenario's, {row}");
        assert_eq!(row["encoder_noise_counts"], 2.0, "{row}");
        for key in ["max_dev_mm", "rms_dev_mm", "end_err_mm", "overshoot_mm", "t_opt_s"] {
            assert!(row[key].as_f64().is_some(), "{key} in {row}");
        }
        // 0.3 s is too short to arrive.
        assert!(row["arrival_s"].is_null() && row["arrival_over_t_opt"].is_null(), "{row}");
    }
    assert!(rows[2]["t_opt_s"].as_f64() > rows[0]["t_opt_s"].as_f64(), "the payload slows the true arm");
}

#[test]
fn out_writes_json_csv_and_a_plot_per_swept_axis() {
    let dir = tempfile::tempdir().unwrap();
    let out = sweep(&[&SMALL_GRID[..], &["--out", dir.path().to_str().unwrap()]].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.starts_with("payload_kg") && table.lines().count() == 1 + 4 + 1, "{table}");
    let json: Vec<Value> =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sweep.json")).unwrap()).unwrap();
    assert_eq!(json.len(), 4);
    let csv = std::fs::read_to_string(dir.path().join("sweep.csv")).unwrap();
    assert!(csv.starts_with("payload_kg,model_inertia_error,") && csv.lines().count() == 1 + 4, "{csv}");
    let svg = std::fs::read_to_string(dir.path().join("sweep-payload-kg.svg")).unwrap();
    assert!(svg.starts_with("<svg") && svg.contains("<polyline") && svg.contains("tip payload"), "{svg:.200}");
    assert!(!dir.path().join("sweep-inertia-error.svg").exists(), "one value: nothing to plot");
}

#[test]
fn encoder_noise_changes_the_run_and_repeats_exactly() {
    let args = ["--controller", "lookahead", "--payload-kg", "0", "--inertia-error", "0", "--friction-error", "0"];
    let noisy = [&args[..], &["--encoder-noise", "0,20", "--json"]].concat();
    let rows = json_rows(&sweep(&noisy));
    assert_eq!(rows.len(), 2);
    assert_ne!(rows[0]["max_dev_mm"], rows[1]["max_dev_mm"], "20 counts of noise show");
    assert_eq!(json_rows(&sweep(&noisy)), rows, "same seed, same runs, whatever the threads did");
}

#[test]
fn a_bad_value_is_refused_with_its_flag_before_anything_runs() {
    for (flag, value, key) in [
        ("--payload-kg", "0,-1", "--payload-kg -1: `arm.payload_kg`"),
        ("--inertia-error", "-1", "--inertia-error -1: `controller.model_inertia_error`"),
        ("--encoder-noise", "-2", "--encoder-noise -2: `encoder.noise_counts`"),
        ("--dob-bandwidth", "0", "--dob-bandwidth 0: `controller`"),
        ("--payload-kg", "x", "--payload-kg"),
    ] {
        let out = sweep(&[flag, value]);
        assert!(!out.status.success(), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(key), "{flag} {value}: {err}");
        assert!(out.stdout.is_empty(), "{flag} {value}: nothing ran");
    }
}
