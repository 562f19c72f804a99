//! The non-real-time side of `identify`: the samples of the run collected from telemetry (as
//! the recorder collects them), their analysis (`scarad_control::identify`), and the report
//! that the daemon answers with and `scaractl identify` prints, plots and writes. A
//! recording of a run (`scaractl record`) gives the same report offline.

use crate::messages::{ArmState, Telemetry};
use anyhow::Context;
use scarad_control::identify::{analyse, period_samples, Complex64, JointFit, MeasurementChain, RunRecord};
use scarad_control::MotionKind;
use scarad_record::BodeCurve;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// A fit whose relative error is above this is flagged: on the simulated arm good runs stay
/// below 2 %.
const POOR_FIT: f64 = 0.1;

/// How a run ended.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Ending {
    /// Every period was run.
    Completed,
    /// The joint neared its soft limit or its following-error limit: it holds where it was.
    Guard,
    /// Stopped (a stop request, a fault or e-stop), the arm then in this state.
    Stopped(ArmState),
    /// Telemetry records were lost (the daemon's queue overflowed): the run has a gap.
    Gap,
}

/// The run's samples of the joint under test, from telemetry.
#[derive(Debug, Clone, Default)]
pub struct Samples {
    /// Time (s).
    pub t_s: Vec<f64>,
    /// Position (rad).
    pub q_rad: Vec<f64>,
    /// Torque commanded (N m).
    pub torque_nm: Vec<f64>,
    /// Position the cycle before the first (rad): the first velocity's difference.
    pub q_before_rad: Option<f64>,
}

/// Collects the run of joint `joint` (0-based) from the telemetry that follows the start.
#[derive(Debug)]
pub struct Collector {
    joint: usize,
    expected: usize,
    samples: Samples,
    last_cycle: Option<u64>,
    ended: Option<Ending>,
}

impl Collector {
    /// For a run of `expected` samples of joint `joint` (0-based).
    pub fn new(joint: usize, expected: u64) -> Collector {
        Collector { joint, expected: expected as usize, samples: Samples::default(), last_cycle: None, ended: None }
    }

    /// One cycle's telemetry.
    pub fn observe(&mut self, t: &Telemetry) {
        if self.ended.is_some() {
            return;
        }
        if t.motion == MotionKind::Identify {
            if self.last_cycle.is_some_and(|c| t.cycle != c + 1) {
                self.ended = Some(Ending::Gap);
                return;
            }
            self.last_cycle = Some(t.cycle);
            self.samples.t_s.push(t.t_s);
            self.samples.q_rad.push(t.q_rad[self.joint]);
            self.samples.torque_nm.push(t.torque_nm[self.joint]);
        } else if self.last_cycle.is_none() {
            self.samples.q_before_rad = Some(t.q_rad[self.joint]);
        } else {
            self.ended = Some(if t.guard_stop {
                Ending::Guard
            } else if self.samples.t_s.len() >= self.expected {
                Ending::Completed
            } else {
                Ending::Stopped(t.state)
            });
        }
    }

    /// How it ended, once it has.
    pub fn ending(&self) -> Option<Ending> {
        self.ended
    }

    /// The samples so far.
    pub fn into_samples(self) -> Samples {
        self.samples
    }
}

/// The response at one excited line, the chain's delay divided out.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResponsePoint {
    /// Hz.
    pub frequency_hz: f64,
    /// The H1 estimate, torque to velocity: |G| (dB re 1 rad/s per N m) and phase (°).
    pub magnitude_db: f64,
    /// Degrees.
    pub phase_deg: f64,
    /// γ².
    pub coherence: f64,
    /// The same with the fitted Coulomb friction's torque taken out (what the fit matches).
    pub linear_magnitude_db: f64,
    /// Degrees.
    pub linear_phase_deg: f64,
    /// The fitted `1/(M s + B)`.
    pub model_magnitude_db: f64,
    /// Degrees.
    pub model_phase_deg: f64,
    /// Whether the fit used this line.
    pub used: bool,
}

/// The run's raw samples, as reported.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RawSamples {
    /// Time (s).
    pub t_s: Vec<f64>,
    /// Torque commanded (N m).
    pub torque_nm: Vec<f64>,
    /// Position (rad).
    pub q_rad: Vec<f64>,
    /// Encoder-difference velocity (rad/s).
    pub velocity_rad_s: Vec<f64>,
}

/// What an identification found.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct IdentifyReport {
    /// The joint (1 or 2).
    pub joint: u8,
    /// The band analysed (Hz).
    pub band_hz: [f64; 2],
    /// The run analysed (s), the first period (settling) included.
    pub duration_s: f64,
    /// The excitation's period (s).
    pub period_s: f64,
    /// The largest torque commanded (N m).
    pub peak_torque_nm: f64,
    /// The largest excursion of the joint from where it started (rad).
    pub excursion_rad: f64,
    /// The joint's nominal inertia in the daemon's configuration (kg m²; none offline).
    pub configured_inertia_kgm2: Option<f64>,
    /// The fit.
    pub fit: JointFit,
    /// The excited lines.
    pub response: Vec<ResponsePoint>,
    /// The samples.
    pub samples: RawSamples,
}

fn db(z: Complex64) -> f64 {
    20.0 * z.norm().log10()
}

impl IdentifyReport {
    /// Analyses the samples of joint `joint` (0-based) sampled every `chain.sample_period_s`
    /// over `band_hz` (the band the run was excited in: it sets the period).
    pub fn analyse(
        joint: usize,
        samples: &Samples,
        band_hz: [f64; 2],
        chain: &MeasurementChain,
    ) -> Result<IdentifyReport, String> {
        let period = period_samples(band_hz[0], 1.0 / chain.sample_period_s);
        let q_before = samples.q_before_rad.or(samples.q_rad.first().copied()).unwrap_or_default();
        let record = RunRecord::from_positions(q_before, &samples.q_rad, &samples.torque_nm, chain.sample_period_s);
        let a = analyse(&record, period, band_hz, chain).map_err(|e| format!("identify joint {}: {e}", joint + 1))?;
        let f = &a.fit;
        let response = (0..a.points.len())
            .filter(|&i| a.excited[i])
            .map(|i| {
                let p = &a.points[i];
                let undelayed = |z| chain.without_delay(z, p.frequency_hz);
                let (h, linear) = (undelayed(p.response), undelayed(a.linear_response[i]));
                let model = undelayed(chain.measured(f.inertia_kgm2, f.damping_nms_per_rad, p.frequency_hz));
                ResponsePoint {
                    frequency_hz: p.frequency_hz,
                    magnitude_db: db(h),
                    phase_deg: h.arg().to_degrees(),
                    coherence: p.coherence,
                    linear_magnitude_db: db(linear),
                    linear_phase_deg: linear.arg().to_degrees(),
                    model_magnitude_db: db(model),
                    model_phase_deg: model.arg().to_degrees(),
                    used: f.used[i],
                }
            })
            .collect();
        let start = samples.q_rad.first().copied().unwrap_or_default();
        Ok(IdentifyReport {
            joint: joint as u8 + 1,
            band_hz,
            duration_s: samples.t_s.len() as f64 * chain.sample_period_s,
            period_s: period as f64 * chain.sample_period_s,
            peak_torque_nm: samples.torque_nm.iter().fold(0.0, |m, t| m.max(t.abs())),
            excursion_rad: samples.q_rad.iter().fold(0.0, |m, q| m.max((q - start).abs())),
            configured_inertia_kgm2: None,
            fit: a.fit.clone(),
            response,
            samples: RawSamples {
                t_s: samples.t_s.clone(),
                torque_nm: samples.torque_nm.clone(),
                q_rad: samples.q_rad.clone(),
                velocity_rad_s: record.velocity_rad_s,
            },
        })
    }
}

impl IdentifyReport {
    /// The text `scaractl identify` prints.
    pub fn summary(&self) -> String {
        let f = &self.fit;
        let j = self.joint;
        let configured = self.configured_inertia_kgm2.map_or(String::new(), |m| {
            format!("  (configured {m} kg m², {:+.1} %)", (f.inertia_kgm2 / m - 1.0) * 100.0)
        });
        [
            format!(
                "joint {j}: {:.1}..{:.1} Hz over {:.2} s (period {:.3} s), peak torque {:.2} N m, excursion {:.2}°",
                self.band_hz[0],
                self.band_hz[1],
                self.duration_s,
                self.period_s,
                self.peak_torque_nm,
                self.excursion_rad.to_degrees()
            ),
            format!("  M̂{j}{j} = {:.5} kg m²{configured}", f.inertia_kgm2),
            format!("  B = {:.4} N m s/rad, Coulomb friction {:.3} N m", f.damping_nms_per_rad, f.coulomb_nm),
            format!(
                "  fit error {:.2} % over {} lines, {:.1}..{:.1} Hz, coherence min {:.4}, mean {:.4}",
                f.relative_error * 100.0,
                f.lines,
                f.band_used_hz[0],
                f.band_used_hz[1],
                f.coherence_min,
                f.coherence_mean
            ),
        ]
        .into_iter()
        .chain((f.relative_error > POOR_FIT).then(|| {
            format!(
                "  warning: the model leaves {:.0} % of the torque unexplained: the joint is not free (held, \
                 touching), or (offline) the band is not the run's, whose lower edge sets the period",
                f.relative_error * 100.0
            )
        }))
        .collect::<Vec<_>>()
        .join("\n")
    }

    /// Writes `identify-jointN-bode.svg` (the measured response and the fit, the paper's
    /// Fig. 2), `identify-jointN-response.csv` (the excited lines) and
    /// `identify-jointN-samples.csv` (the run) into `dir`; returns their paths.
    pub fn write_files(&self, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let file = |what: &str| dir.join(format!("identify-joint{}-{what}", self.joint));
        let (bode, response, samples) = (file("bode.svg"), file("response.csv"), file("samples.csv"));
        let r = &self.response;
        let curve = |label: String, measured, pick: fn(&ResponsePoint) -> (f64, f64, f64)| BodeCurve {
            label,
            points: r.iter().map(pick).collect(),
            measured,
        };
        let j = self.joint;
        let curves = [
            curve("measured H1".into(), true, |p| (p.frequency_hz, p.magnitude_db, p.phase_deg)),
            curve("measured, Coulomb friction's torque removed".into(), true, |p| {
                (p.frequency_hz, p.linear_magnitude_db, p.linear_phase_deg)
            }),
            curve(
                format!(
                    "fit 1/(M̂ s + B): M̂{j}{j} = {:.4} kg m², B = {:.3} N m s/rad",
                    self.fit.inertia_kgm2, self.fit.damping_nms_per_rad
                ),
                false,
                |p| (p.frequency_hz, p.model_magnitude_db, p.model_phase_deg),
            ),
        ];
        scarad_record::write_bode_plot(&bode, &format!("Joint {j}: torque to velocity"), &curves)
            .map_err(|e| anyhow::anyhow!("writing {}: {e}", bode.display()))?;
        let mut w = csv::Writer::from_path(&response).with_context(|| format!("creating {}", response.display()))?;
        for p in r {
            w.serialize(p).with_context(|| format!("writing {}", response.display()))?;
        }
        w.flush().with_context(|| format!("writing {}", response.display()))?;
        let mut w = csv::Writer::from_path(&samples).with_context(|| format!("creating {}", samples.display()))?;
        let s = &self.samples;
        w.write_record(["t_s", "torque_nm", "q_rad", "velocity_rad_s"])?;
        for k in 0..s.t_s.len() {
            w.write_record([s.t_s[k], s.torque_nm[k], s.q_rad[k], s.velocity_rad_s[k]].map(|v| v.to_string()))
                .with_context(|| format!("writing {}", samples.display()))?;
        }
        w.flush().with_context(|| format!("writing {}", samples.display()))?;
        Ok(vec![bode, response, samples])
    }
}
