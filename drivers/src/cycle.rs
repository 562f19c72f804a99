//! The per-cycle API for the real-time thread: SYNC, collect TPDOs against a deadline, RPDOs.
//!
//! Nothing here allocates, logs or formats (checked by `tests/no_alloc.rs`); the only
//! blocking is the bus receive, bounded by the caller's deadline.

use std::time::{Duration, Instant};

use thiserror::Error;

use crate::bus::{BusError, BusFaults, CanBus};
use crate::canopen::emcy::Emergency;
use crate::canopen::heartbeat::NodeHealth;
use crate::canopen::pdo::{Rpdo1, Tpdo1};
use crate::canopen::NodeId;
use crate::cia402::{DriveState, DriveTarget, ScaleError, Statusword, DIGITAL_OUTPUT_BRAKE};
use crate::master::{Drive, Master};

// Bounds the drain of frames queued between cycles, so a babbling node cannot hold the
// cycle (the rest is read in the next cycle).
const MAX_DRAIN: usize = 64;

/// One drive's TPDO data of this cycle, in SI units.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sample {
    /// The statusword.
    pub statusword: Statusword,
    /// The state it encodes (`None`: an undefined bit pattern).
    pub state: Option<DriveState>,
    /// Joint angle, rad.
    pub position_rad: f64,
    /// Torque actual, N m.
    pub torque_nm: f64,
    /// Joint velocity from TPDO2, rad/s (`None` when TPDO2 is not configured or missing).
    pub velocity_rad_s: Option<f64>,
    /// The TPDO1 as received.
    pub raw: Tpdo1,
}

/// What the cycle learnt about one drive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriveFeedback {
    /// The drive.
    pub node: NodeId,
    /// TPDO1 (and TPDO2) data, `None` if TPDO1 did not arrive by the deadline.
    pub sample: Option<Sample>,
    /// Some configured TPDO did not arrive by the deadline.
    pub missing: bool,
    /// A TPDO of an earlier cycle arrived after its deadline (seen before this SYNC).
    pub late: bool,
    /// The heartbeat consumer considers the drive lost.
    pub lost: bool,
    /// An EMCY received since the previous cycle.
    pub emergency: Option<Emergency>,
}

/// The result of [`Master::begin_cycle`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Feedback<const N: usize> {
    /// Per axis, in configuration order.
    pub drives: [DriveFeedback; N],
    /// Bus faults reported since the previous cycle.
    pub faults: BusFaults,
    /// How long the cycle waited after its SYNC until every TPDO was in (or the deadline
    /// passed): the drives' answer and the frames' bus time, not the master's work.
    pub tpdo_wait: Duration,
}

impl<const N: usize> Feedback<N> {
    /// The drives whose TPDOs did not arrive in time.
    pub fn missing(&self) -> impl Iterator<Item = NodeId> + '_ {
        self.drives.iter().filter(|d| d.missing).map(|d| d.node)
    }

    /// Every TPDO arrived, no drive is lost and the bus reported nothing.
    pub fn is_clean(&self) -> bool {
        self.faults.is_empty() && self.drives.iter().all(|d| !d.missing && !d.late && !d.lost)
    }
}

/// Why [`Master::finish_cycle`] sent nothing.
#[derive(Debug, Error)]
#[non_exhaustive]
pub enum CycleError {
    /// A commanded torque is not finite or beyond the drive's max torque; clip first.
    #[error("{node}: {source}")]
    Torque {
        /// The drive.
        node: NodeId,
        /// The scaling error.
        source: ScaleError,
    },
    /// The transport failed.
    #[error(transparent)]
    Bus(#[from] BusError),
}

impl Drive {
    fn enabled(&self) -> bool {
        self.sm.target() == DriveTarget::Enabled
            && self.status.and_then(Statusword::state) == Some(DriveState::OperationEnabled)
    }

    fn collected(&self) -> bool {
        self.tpdo1.is_some() && (!self.config.velocity_tpdo || self.tpdo2.is_some())
    }

    fn feedback(&self, health: Option<NodeHealth>) -> DriveFeedback {
        let c = &self.config;
        let sample = self.tpdo1.map(|raw| Sample {
            statusword: Statusword(raw.statusword),
            state: Statusword(raw.statusword).state(),
            position_rad: c.position.to_rad(raw.position),
            torque_nm: c.torque.to_nm(raw.torque),
            velocity_rad_s: self.tpdo2.map(|v| c.position.velocity_to_rad_s(v.velocity)),
            raw,
        });
        DriveFeedback {
            node: c.node,
            sample,
            missing: !self.collected(),
            late: self.late,
            lost: health == Some(NodeHealth::Lost),
            emergency: self.new_emcy,
        }
    }
}

impl<B: CanBus, const N: usize> Master<B, N> {
    /// Starts a cycle: accounts for frames queued since the last one, sends the master
    /// heartbeat if due and the SYNC, then collects every drive's TPDOs until all have
    /// arrived or `deadline` passes. Does not allocate.
    pub fn begin_cycle(&mut self, deadline: Instant) -> Result<Feedback<N>, BusError> {
        for d in &mut self.drives {
            d.tpdo1 = None;
            d.tpdo2 = None;
            d.new_emcy = None;
            d.late = false;
        }
        self.faults = BusFaults::NONE;
        // Anything already queued belongs to an earlier cycle.
        self.collecting = false;
        let now = Instant::now();
        for _ in 0..MAX_DRAIN {
            match self.recv_until(now)? {
                Some(event) => self.dispatch(event, now),
                None => break,
            }
        }
        self.service_heartbeat(now)?;
        let sync = self.sync.next_frame();
        self.send(&sync)?;
        let synced = Instant::now();
        self.collecting = true;
        // A long deadline (lockstep's) is waited out with the master's heartbeat going, so
        // that the drives do not take the master for lost while it waits for them; a drive
        // whose heartbeat is lost is not waited for.
        let collected = loop {
            let heartbeats = &self.heartbeats;
            let lost = |d: &Drive| heartbeats.health(d.config.node) == Some(NodeHealth::Lost);
            if self.drives.iter().all(|d| d.collected() || lost(d)) {
                break Ok(());
            }
            match self.receive_serviced(deadline) {
                Ok(Some(event)) => self.dispatch(event, Instant::now()),
                Ok(None) if Instant::now() >= deadline => break Ok(()),
                Ok(None) => {}
                Err(e) => break Err(e),
            }
        };
        let tpdo_wait = synced.elapsed();
        self.collecting = false;
        collected?;
        // Run the consumer (it yields newly lost nodes; health() reports them from now on).
        self.heartbeats.check(Instant::now()).for_each(drop);
        let heartbeats = &self.heartbeats;
        Ok(Feedback {
            drives: core::array::from_fn(|i| {
                let d = &self.drives[i];
                d.feedback(heartbeats.health(d.config.node))
            }),
            faults: self.faults,
            tpdo_wait,
        })
    }

    /// Ends a cycle: sends each drive its RPDO1 with the controlword of its state machine, the
    /// target torque in N m (zero unless the drive is enabled and targeted so) and, with a
    /// holding brake, the brake command of [`Master::set_brake`]. Every
    /// torque is checked first; on an error nothing is sent. Does not allocate.
    pub fn finish_cycle(&mut self, torque_nm: &[f64; N]) -> Result<(), CycleError> {
        let mut permille = [0i16; N];
        for ((p, d), nm) in permille.iter_mut().zip(&self.drives).zip(torque_nm) {
            let value = d
                .config
                .torque
                .to_permille(*nm)
                .map_err(|source| CycleError::Torque { node: d.config.node, source })?;
            if d.enabled() {
                *p = value;
            }
        }
        Ok(self.send_rpdos(permille)?)
    }

    pub(crate) fn send_rpdos(&mut self, permille: [i16; N]) -> Result<(), BusError> {
        for (axis, target_torque) in permille.into_iter().enumerate() {
            let d = &mut self.drives[axis];
            let controlword = d.sm.next(d.status.unwrap_or_default());
            let brake = if d.brake_engaged { DIGITAL_OUTPUT_BRAKE } else { 0 };
            let digital_outputs = d.config.brake.map(|_| brake);
            let frame = Rpdo1 { controlword, target_torque, digital_outputs }.encode(d.config.node);
            self.send(&frame)?;
        }
        Ok(())
    }
}
