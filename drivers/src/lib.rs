//! CAN transport and the CANopen CiA 402 master for scarad.
//!
//! Two CiA 402 servo drives in cyclic synchronous torque mode (CST, 0x6060 = 10) on a classic
//! CAN bus, with the frame layout of DESIGN.md §4. The layers, bottom up:
//!
//! - [`Frame`]: the crate's `Copy` frame type (11-bit [`CanId`], up to 8 bytes).
//! - [`bus`]: the [`CanBus`](bus::CanBus) trait with two transports, [`SocketCanBus`]
//!   (Linux SocketCAN, error frames decoded) and [`MemoryBus`] (in-process broadcast bus).
//! - [`frame_bits`], [`FrameSet`], [`Traffic`]: worst-case frame lengths, the cycle's bus load
//!   and the frames counted.
//! - [`canopen`]: CiA 301 codecs and services: NMT, SYNC, heartbeat, EMCY, SDO client, PDOs.
//! - [`cia402`]: the statusword/controlword state machine, unit scaling, start-up
//!   configuration.
//! - [`Master`]: bring-up ([`Master::bring_up`]) and the allocation-free per-cycle API
//!   ([`Master::begin_cycle`] with its [`Feedback`], [`Master::finish_cycle`]).
//!
//! # Bring-up and the cycle
//!
//! The master waits for both drives' boot-up messages, configures them by SDO in
//! pre-operational (PDO mapping, transmission types, heartbeats, rated and max torque, how they
//! stop by themselves, a holding brake's output, CST verified through 0x6061), starts them and walks the CiA 402 state machine to Operation
//! enabled. Then each cycle sends SYNC, collects the TPDOs against a deadline and sends the
//! RPDOs:
//!
//! ```no_run
//! use std::time::{Duration, Instant};
//! use scarad_drivers::bus::MemoryBus;
//! use scarad_drivers::canopen::NodeId;
//! use scarad_drivers::cia402::{Direction, DriveConfig, DriveTarget, PositionScale, TorqueScale};
//! use scarad_drivers::{Master, MasterConfig};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let bus = MemoryBus::new();
//! // The drives (e.g. vcan-sim) attach their own endpoints: `bus.endpoint()` each.
//! let drive = |node: u8, rated_mnm: u32, max_permille: u16| -> Result<DriveConfig, Box<dyn std::error::Error>> {
//!     let counts = PositionScale::new(1 << 20, 0, Direction::Normal)?;
//!     Ok(DriveConfig::new(NodeId::new(node)?, counts, TorqueScale::new(rated_mnm, max_permille)?))
//! };
//! // Joint 1: 50 N m rated, 2300 ‰ = 115 N m; joint 2: 10 N m rated, 1500 ‰ = 15 N m.
//! let config = MasterConfig::new(NodeId::new(127)?, [drive(1, 50_000, 2300)?, drive(2, 10_000, 1500)?]);
//! let mut master = Master::new(bus.endpoint(), config)?;
//! master.bring_up()?; // both drives in Operation enabled, CST
//!
//! let period = Duration::from_millis(1);
//! let mut next = Instant::now() + period;
//! loop {
//!     // Collect until 800 µs into the cycle; the report says which node was late or missing.
//!     let feedback = master.begin_cycle(next - Duration::from_micros(200))?;
//!     if let Some(node) = feedback.missing().next() {
//!         eprintln!("{node}: TPDO missing");
//!         master.set_all_targets(DriveTarget::QuickStop);
//!     }
//!     let q: Vec<f64> = feedback.drives.iter().map(|d| d.sample.map_or(0.0, |s| s.position_rad)).collect();
//!     let torque = [-10.0 * q[0], -2.0 * q[1]]; // the controller goes here (clipped to the limits)
//!     master.finish_cycle(&torque)?;
//!     std::thread::sleep(next.saturating_duration_since(Instant::now()));
//!     next += period;
//! }
//! # }
//! ```
//!
//! (The loop above allocates in its `Vec` and `eprintln!`; the real-time daemon keeps
//! everything fixed-size, as `tests/no_alloc.rs` checks for the master itself.)
//!
//! # Threads
//!
//! A [`Master`] is driven by one thread. A [`MemoryBus`] is shared by cloning the handle;
//! each participant takes its own [`MemoryEndpoint`](bus::MemoryEndpoint) (`Send`) and
//! receives every frame the other endpoints send.

pub mod bus;
mod bus_load;
pub mod canopen;
pub mod cia402;
mod cycle;
mod frame;
mod homing;
mod master;
pub mod service_sdo;

pub use bus::{MemoryBus, SocketCanBus};
pub use bus_load::{frame_bits, FrameCount, FrameSet, Traffic};
pub use cycle::{CycleError, DriveFeedback, Feedback, Sample};
pub use frame::{CanId, Frame, FrameError};
pub use homing::HomingFailure;
pub use master::{BringUpError, BringUpStep, FrameCounters, Master, MasterConfig, Probe};
