//! The arm driver: executes joint trajectories within the robot's limits and speeds, publishes
//! the arm's state, stops on a Stop command, and stops by itself when a motion's commander goes
//! silent (watchdog). The same [`supervisor`] (pure logic: checks, splices, timing, watchdog)
//! runs in front of whichever [`plant`] moves the joints: the simulated arm, a CRI robot
//! controller ([`cri_plant`]) or a ROS 2 arm ([`ros2_plant`]), chosen by the cell file's
//! [`config`]. [`sim_base`] is a simulated mobile base under the arm, with odometry drift (pure
//! logic); [`service`] is the bus loop, and [`command_gaps`] tells it where a silence between
//! commands came from; [`sim_stamping`] stamps the simulated arm's states as a real driver
//! would in a cell with `[sim.errors]`.

pub mod command_gaps;
pub mod config;
pub mod cri_plant;
pub mod plant;
pub mod ros2_plant;
pub mod service;
pub mod sim_base;
pub mod sim_stamping;
pub mod supervisor;
