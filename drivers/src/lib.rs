//! CAN transport and the CANopen CiA 402 master (in progress: see issue 3).
