//! vcan-sim: the simulated SCARA arm (its plant), scenario files, and offline experiments that
//! run the scarad controller on the plant without a bus.

pub mod offline;
pub mod plant;
pub mod plots;
pub mod report;
pub mod scenario;
