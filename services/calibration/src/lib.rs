//! Hand-eye calibration of an eye-in-hand camera (T_flange_camera) from views of a checkerboard.
