//! CAN transports and the CANopen subset.
