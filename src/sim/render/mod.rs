//! Frame rendering for the simulator.
