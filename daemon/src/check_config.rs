//! `scarad check-config FILE [--probe]`: the configuration checked as the daemon checks it at
//! start, what it configures on each drive, and with `--probe` what the drives on its bus say
//! they are, asked by SDO only: nothing is written to them and nothing is enabled.

use crate::config::Config;
use crate::daemon::{master_config, on_the_bus, OnTheBus};
use anyhow::Context;
use scarad_drivers::bus::CanBus;
use scarad_drivers::cia402::{DriveConfig, DriveStop};
use scarad_drivers::{Master, Probe};
use std::fmt::Write;
use std::path::Path;

/// The report on `file`, or why it is unusable (or, probing, why a drive is not what it says).
pub fn report(file: &Path, probe: bool) -> anyhow::Result<String> {
    let mut config = Config::load(file)?;
    // The zeros the daemon would apply at start, checked as it checks them.
    let zeros = crate::zero::apply(&mut config)?;
    let mut out = format!("{}: valid\n", file.display());
    let drives: Vec<DriveConfig> =
        (0..2).map(|j| config.drive_config(j).map_err(anyhow::Error::msg)).collect::<Result<_, _>>()?;
    for (j, drive) in drives.iter().enumerate() {
        let taught = zeros.joint(j).is_some();
        writeln!(out, "joint {}: {}", j + 1, describe(&config, j, drive, taught)).expect("a String");
    }
    if probe {
        let probes = probe_drives(&config)?;
        for (drive, probe) in drives.iter().zip(probes) {
            writeln!(out, "{}", describe_probe(drive, &probe)).expect("a String");
        }
    }
    Ok(out)
}

/// What the configuration writes to and expects of joint `j`'s drive.
fn describe(config: &Config, j: usize, drive: &DriveConfig, zeros_taught: bool) -> String {
    let d = &config.drives;
    let sheet = match (&d.eds, &drive.identity) {
        (Some(paths), Some(id)) => format!(
            "data sheet {} (vendor-ID {:#010x}, product code {:#010x}{})",
            paths[j].display(),
            id.vendor_id,
            id.product_code,
            id.revision.map_or(String::new(), |r| format!(", revision {r:#010x}"))
        ),
        _ => "no data sheet (any CiA 402 drive)".into(),
    };
    let rated = if drive.rated_torque_from_drive {
        "rated torque 0x6076 read from the drive".to_string()
    } else {
        format!("rated torque 0x6076 = {} mN m written", drive.torque.rated_mnm())
    };
    let zero = match (drive.homing, zeros_taught) {
        (Some(h), _) => {
            format!("homed by the drive (method {}, home offset {} counts)", h.method, h.home_offset_counts)
        }
        (None, true) => format!("zero taught at {} counts (`scaractl zero`)", d.offset_counts[j]),
        (None, false) => format!("zero at {} counts (drives.offset_counts)", d.offset_counts[j]),
    };
    let stop = match drive.stop {
        Some(DriveStop::QuickStop { deceleration_rad_s2 }) => format!("quick stop at {deceleration_rad_s2:.1} rad/s²"),
        Some(DriveStop::TorqueOff) => "torque off".into(),
        None => "its own stop".into(),
    };
    format!(
        "node {}, {sheet}; {} counts per joint revolution ({} per motor revolution × gear {}), {zero}; {rated}; \
         max torque {:.3} N m at the joint; on a fault or a silent master: {stop}",
        drive.node.raw(),
        drive.position.counts_per_joint_rev(),
        d.counts_per_rev[j],
        d.gear_ratio[j],
        d.max_torque_nm[j],
    )
}

/// What a drive said it is.
fn describe_probe(drive: &DriveConfig, probe: &Probe) -> String {
    let torque = if drive.rated_torque_from_drive {
        drive.torque.with_rated(probe.rated_torque_mnm).ok()
    } else {
        Some(drive.torque)
    };
    let limit = torque.map_or(String::new(), |t| {
        format!(": max torque {} ‰ = {:.3} N m at the joint", t.max_permille(), t.limit_nm())
    });
    format!(
        "node {}: device type {:#010x} (CiA 402), vendor-ID {:#010x}, product code {:#010x}, revision {}, \
         rated torque {} mN m{limit}",
        drive.node.raw(),
        probe.device_type,
        probe.vendor_id,
        probe.product_code,
        probe.revision.map_or("none".into(), |r| format!("{r:#010x}")),
        probe.rated_torque_mnm,
    )
}

/// The drives on the configuration's bus, probed ([`Master::probe`]).
fn probe_drives(config: &Config) -> anyhow::Result<[Probe; 2]> {
    struct Probing<'a>(&'a Config);
    impl OnTheBus for Probing<'_> {
        type Output = [Probe; 2];
        fn config(&self) -> &Config {
            self.0
        }
        fn run<B: CanBus + Send + 'static>(self, bus: B) -> anyhow::Result<[Probe; 2]> {
            let mut master = Master::new(bus, master_config(self.0)?).context("master configuration")?;
            master.probe().context("probing the drives")
        }
    }
    on_the_bus(Probing(config))
}

#[cfg(all(test, feature = "sim"))]
mod tests {
    use super::*;

    const SIM: &str = include_str!("../../examples/scarad-sim.toml");

    /// `text` written to a scratch directory with both data sheets beside it, checked.
    fn report_on(text: &str, probe: bool) -> anyhow::Result<String> {
        let dir = tempfile::tempdir().unwrap();
        let sheets = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/eds");
        for name in ["vcan-sim-drive.eds", "example-geared-cst-drive.eds"] {
            std::fs::copy(sheets.join(name), dir.path().join(name)).unwrap();
        }
        let file = dir.path().join("scarad.toml");
        std::fs::write(&file, text).unwrap();
        report(&file, probe)
    }

    #[test]
    fn the_embedded_arms_drives_are_described_and_probed() {
        let out = report_on(SIM, true).unwrap();
        assert!(out.contains("joint 2: node 2, no data sheet (any CiA 402 drive); 1048576 counts"), "{out}");
        assert!(out.contains("rated torque 0x6076 = 15000 mN m written"), "{out}");
        assert!(
            out.contains("(1048576 per motor revolution × gear 1), zero at 0 counts (drives.offset_counts)"),
            "{out}"
        );
        assert!(
            out.contains("node 2: device type 0x00020192 (CiA 402), vendor-ID 0x00000000, product code 0x53434152"),
            "{out}"
        );
    }

    #[test]
    fn taught_zeros_and_homing_are_described_and_a_stale_zero_refused() {
        let state = tempfile::tempdir().unwrap();
        let with_state = format!("{SIM}\n[state]\ndirectory = \"{}\"\n", state.path().display());
        let config = Config::parse(&with_state, Path::new("scarad.toml")).unwrap();
        crate::zero::teach(&config, 0, 4000, 10.0).unwrap();
        let out = report_on(&with_state, false).unwrap();
        let offset = 4000 - (10.0 / 360.0 * 1_048_576.0f64).round() as i32;
        assert!(out.contains(&format!("joint 1: node 1, no data sheet (any CiA 402 drive); 1048576 counts per joint revolution (1048576 per motor revolution × gear 1), zero taught at {offset} counts")), "{out}");
        let geared =
            with_state.replacen("counts_per_rev = [1048576, 1048576]", "counts_per_rev = [524288, 1048576]", 1);
        let e = format!("{:#}", report_on(&geared, false).unwrap_err());
        assert!(e.contains("zero.toml: joint 1's zero was taught on node 1, 1048576 counts per revolution"), "{e}");
        let homed = with_state.replacen(
            "\n[cycle]",
            "\n[[drives.homing]]\njoint = 2\nmethod = 37\nswitch_speed_deg_s = 1.0\nzero_speed_deg_s = 1.0\n\
             acceleration_deg_s2 = 10.0\nhome_deg = 90.0\ntimeout_s = 5.0\n\n[cycle]",
            1,
        );
        let out = report_on(&homed, false).unwrap();
        assert!(out.contains("homed by the drive (method 37, home offset 262144 counts)"), "{out}");
    }

    #[test]
    fn a_geared_drive_of_another_make_is_probed_for_its_rated_torque() {
        // Joint 2 on the commercial drive's data sheet, behind 8:1, its motor rated 2.5 N m
        // (read-only): scarad's configuration leaves the rated torque to the drive.
        let text = SIM
            .replacen("[drives]\n", "[drives]\neds = [\"vcan-sim-drive.eds\", \"example-geared-cst-drive.eds\"]\n", 1)
            .replacen(
                "counts_per_rev = [1048576, 1048576]",
                "counts_per_rev = [1048576, 131072]\ngear_ratio = [1.0, 8.0]",
                1,
            )
            .replacen("rated_torque_nm = [115.0, 15.0]\n", "", 1)
            + "\n[bus.sim.drives]\neds = [\"vcan-sim-drive.eds\", \"example-geared-cst-drive.eds\"]\n\
               gear_ratio = [1.0, 8.0]\nmotor_rated_torque_nm = [115.0, 2.5]\n";
        let out = report_on(&text, true).unwrap();
        assert!(
            out.contains("joint 2: node 2, data sheet example-geared-cst-drive.eds (vendor-ID 0x000004d2"),
            "{out}"
        );
        assert!(out.contains("1048576 counts per joint revolution (131072 per motor revolution × gear 8)"), "{out}");
        assert!(out.contains("rated torque 0x6076 read from the drive"), "{out}");
        assert!(out.contains("rated torque 2500 mN m: max torque 750 ‰ = 15.000 N m at the joint"), "{out}");
        // The same drive with the rated torque configured: the data sheet has it read-only,
        // refused before any drive is asked, naming the key and the object.
        let written =
            text.replacen("gear_ratio = [1.0, 8.0]\n", "gear_ratio = [1.0, 8.0]\nrated_torque_nm = [115.0, 2.5]\n", 1);
        let e = format!("{:#}", report_on(&written, true).unwrap_err());
        assert!(e.contains("`drives.eds`") && e.contains("0x6076:00 is ReadOnly"), "{e}");
        // On the bus, vcan-sim's own drive where the data sheet is the commercial one: refused
        // by the probe, naming the object.
        let other = text.replacen(
            "eds = [\"vcan-sim-drive.eds\", \"example-geared-cst-drive.eds\"]\ngear",
            "eds = [\"vcan-sim-drive.eds\", \"vcan-sim-drive.eds\"]\ngear",
            1,
        );
        let e = format!("{:#}", report_on(&other, true).unwrap_err());
        assert!(
            e.contains(
                "probing the drives: node 2: vendor-ID 0x1018:01 is 0x00000000, the configured drive's is 0x000004d2"
            ),
            "{e}"
        );
    }
}
