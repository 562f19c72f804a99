//! vcan-sim: the simulated SCARA arm (its plant), offline experiments that run the scarad
//! controller on the plant without a bus, and the two emulated CiA 402 drives that put the
//! plant on a CAN bus; sweeps of the offline runs over model mismatch and noise. Scenario
//! files are `scarad_config`'s, runs and their reports `scarad_record`'s.

pub mod cli;
pub mod control_socket;
pub mod drive;
pub mod offline;
pub mod plant;
pub mod runner;
pub mod sim;
pub mod sim_config;
pub mod sweep;
