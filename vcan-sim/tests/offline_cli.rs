//! The `vcan-sim offline` command line: JSON keys, files written, and bad input.

use std::process::Command;

fn vcan_sim() -> Command {
    Command::new(env!("CARGO_BIN_EXE_vcan-sim"))
}

fn paper_line() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/paper-line.toml")
}

#[test]
fn json_has_one_object_per_controller_with_the_documented_keys() {
    let out = vcan_sim().args(["offline", "--json", "--scenario"]).arg(paper_line()).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let rows: Vec<serde_json::Value> = serde_json::from_slice(&out.stdout).unwrap();
    let names: Vec<_> = rows.iter().map(|r| r["controller"].as_str().unwrap()).collect();
    assert_eq!(names, ["pd", "pd-dob", "proposed", "lookahead", "topp"]);
    for row in &rows {
        let t_opt = row["t_opt_s"].as_f64().unwrap();
        assert!((t_opt - 0.460).abs() < 0.005, "{row}");
        match row["arrival_s"].as_f64() {
            Some(arrival) => {
                assert!((row["arrival_over_t_opt"].as_f64().unwrap() - arrival / t_opt).abs() < 1e-12, "{row}")
            }
            None => assert!(row["arrival_over_t_opt"].is_null(), "{row}"),
        }
        for key in ["max_dev_mm", "rms_dev_mm", "end_err_mm", "overshoot_mm"] {
            assert!(row[key].as_f64().is_some(), "{key} in {row}");
        }
        assert!(row.get("arrival_s").is_some());
        assert_eq!(row["sat_s"].as_array().unwrap().len(), 2);
        let proposed = row["controller"] == "proposed";
        assert_eq!(row.get("start_accel_max").is_some(), proposed, "{row}");
    }
    let accel = rows[2]["start_accel_max"].as_array().unwrap();
    assert!((accel[0].as_f64().unwrap() - 4.95).abs() < 0.1 && (accel[1].as_f64().unwrap() + 22.0).abs() < 0.44);
}

#[test]
fn out_writes_csv_and_plots() {
    let dir = tempfile::tempdir().unwrap();
    let out = vcan_sim()
        .args(["offline", "--controller", "proposed", "--pd-rate", "1000", "--scenario"])
        .arg(paper_line())
        .arg("--out")
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let table = String::from_utf8(out.stdout).unwrap();
    assert!(table.contains("PD/DOB 1000 Hz, modifier 1000 Hz") && table.contains("proposed"), "{table}");
    let csv = std::fs::read_to_string(dir.path().join("proposed.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    for column in [
        "t_s",
        "q1_rad",
        "qd2_rad_s",
        "tau_cmd1_nm",
        "tau_applied1_nm",
        "dhat1_nm",
        "tip_x_m",
        "ref_x_m",
        "mod_x_m",
        "deviation_mm",
    ] {
        assert!(header.split(',').any(|c| c == column), "{column} missing from {header}");
    }
    assert_eq!(lines.count(), 1000, "1 s at 1 kHz");
    for plot in ["path.svg", "deviation.svg", "proposed-speed.svg", "proposed-torque.svg"] {
        let svg = std::fs::read_to_string(dir.path().join(plot)).unwrap();
        assert!(svg.starts_with("<svg") && svg.contains("<polyline"), "{plot}");
    }
}

#[test]
fn a_bad_scenario_is_refused_with_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.toml");
    let text = std::fs::read_to_string(paper_line()).unwrap().replace("dob_order = 2", "dob_ordr = 2");
    std::fs::write(&bad, text).unwrap();
    let out = vcan_sim().args(["offline", "--scenario"]).arg(&bad).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bad.toml") && err.contains("dob_ordr"), "{err}");
    assert!(out.stdout.is_empty(), "nothing ran");
}

#[test]
fn rates_that_do_not_divide_are_refused() {
    let out = vcan_sim().args(["offline", "--pd-rate", "1500", "--scenario"]).arg(paper_line()).output().unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("`rates`") && err.contains("divide"), "{err}");
}
