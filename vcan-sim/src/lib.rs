//! vcan-sim: the simulated SCARA arm (its plant), scenario files, and offline experiments that
//! run the scarad controller on the plant without a bus, and the two emulated CiA 402 drives
//! that put the plant on a CAN bus; sweeps of the offline runs over model mismatch and noise.

pub mod cli;
pub mod control_socket;
pub mod drive;
pub mod offline;
pub mod plant;
pub mod plots;
pub mod report;
pub mod runner;
pub mod scenario;
pub mod sim;
pub mod sim_config;
pub mod sweep;
pub mod toml_file;
