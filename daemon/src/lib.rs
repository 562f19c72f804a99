//! scarad: the real-time daemon that owns the arm, and the pieces `scaractl` shares with it.
//!
//! The control thread ([`control_loop`]) runs the bus cycle and the controller; everything
//! else ([`server`], [`status`], [`recording`], [`planner`]) runs on the non-real-time side and talks to
//! it through the wait-free queues of [`messages`].

pub mod cli;
pub mod client;
pub mod config;
pub mod control_loop;
pub mod ctl_cli;
pub mod daemon;
pub mod demo;
pub mod identify;
pub mod inprocess;
pub mod latency;
pub mod memory;
pub mod messages;
pub mod planner;
pub mod protocol;
pub mod realtime;
pub mod recording;
pub mod requests;
pub mod server;
pub mod status;
