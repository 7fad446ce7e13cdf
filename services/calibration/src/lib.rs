//! Hand-eye calibration of the eye-in-hand camera, T_flange_camera, from views of a fixed
//! checkerboard: locating the board in an image ([`detect`]), OpenCV's `calibrateHandEye` with
//! the Tsai, Park and Daniilidis methods and each one's residual ([`handeye`]), where the arm
//! looks from ([`poses`]), the routine on a simulated cell ([`simulated`]) and writing the
//! result into the cell file ([`cell_file`]).

pub mod cell_file;
pub mod detect;
pub mod handeye;
pub mod poses;
pub mod simulated;
