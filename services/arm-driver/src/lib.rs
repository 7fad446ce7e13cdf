//! The arm driver: executes joint trajectories within the robot's limits and speeds, publishes
//! the arm's state, stops on a Stop command, and stops by itself when a motion's commander goes
//! silent (watchdog). [`sim_arm`] is the simulated backend (pure logic); [`sim_base`] a simulated
//! mobile base under the arm, with odometry drift (pure logic); [`service`] is the bus loop.

pub mod service;
pub mod sim_arm;
pub mod sim_base;
