//! Hand-eye calibration of the eye-in-hand camera, T_flange_camera, from views of a fixed
//! checkerboard: the board and the routine's settings from the cell file ([`settings`]), where
//! the arm looks from ([`poses`]), locating the board in an image ([`detect`]), OpenCV's
//! `calibrateHandEye` with the Tsai, Park and Daniilidis methods and each one's residual
//! ([`handeye`]), writing the result into the cell file ([`cell_file`]) — all pure logic — and
//! the routine driving a running cell's arm-driver and camera over the bus ([`routine`]).

pub mod cell_file;
pub mod depth_scale;
pub mod detect;
pub mod handeye;
pub mod latency;
pub mod poses;
pub mod routine;
pub mod settings;
