//! Owners of the librealsense2 objects that realsense-rust 1.3 keeps out of reach: its context,
//! config and pipeline hold their raw pointers privately and it has no playback control, so a
//! recording could not be played non-real-time through it. This module makes them with
//! realsense-sys and hands back realsense-rust's own types wherever it has one (`Device`,
//! `PipelineProfile`, `CompositeFrame`), so the rest of the source uses the safe crate.

use anyhow::{Context as _, bail};
use realsense_rust::device::Device;
use realsense_rust::frame::CompositeFrame;
use realsense_rust::kind::{Rs2Format, Rs2StreamKind};
use realsense_rust::pipeline::PipelineProfile;
use realsense_sys as sys;
use std::ffi::{CStr, CString};
use std::path::Path;
use std::ptr::{NonNull, null_mut};
use std::time::Duration;

/// Turns an `rs2_error` (freeing it) into an error naming the failed call and librealsense's
/// message; `Ok` when there is none.
fn check(err: *mut sys::rs2_error) -> anyhow::Result<()> {
    if err.is_null() {
        return Ok(());
    }
    // SAFETY: a non-null `rs2_error` from a librealsense call, read before it is freed once.
    let (function, message) = unsafe {
        let text = |p: *const std::os::raw::c_char| {
            if p.is_null() {
                String::new()
            } else {
                CStr::from_ptr(p).to_string_lossy().into_owned()
            }
        };
        let out = (
            text(sys::rs2_get_failed_function(err)),
            text(sys::rs2_get_error_message(err)),
        );
        sys::rs2_free_error(err);
        out
    };
    bail!("librealsense {function}: {message}")
}

/// Calls a librealsense function that reports errors through its last argument.
macro_rules! rs2 {
    ($f:ident($($arg:expr),* $(,)?)) => {{
        let mut err = null_mut::<sys::rs2_error>();
        // SAFETY: every caller passes live objects it owns and valid C strings.
        let out = unsafe { sys::$f($($arg,)* &mut err) };
        check(err).map(|()| out)
    }};
}

/// A librealsense context: the session through which devices are found and pipelines run.
pub struct Context(NonNull<sys::rs2_context>);

impl Context {
    /// Opens a session; librealsense checks that it is compatible with the API version of
    /// realsense-sys's bindings (2.56; any later 2.x is).
    pub fn new() -> anyhow::Result<Self> {
        let ptr = rs2!(rs2_create_context(sys::RS2_API_VERSION as i32))?;
        NonNull::new(ptr)
            .map(Self)
            .context("librealsense returned no context")
    }

    /// The devices connected now (no playback devices).
    pub fn devices(&self) -> anyhow::Result<Vec<Device>> {
        let list = rs2!(rs2_query_devices(self.0.as_ptr()))?;
        let list = NonNull::new(list).context("librealsense returned no device list")?;
        let devices = (|| {
            let count = rs2!(rs2_get_device_count(list.as_ptr()))?;
            (0..count)
                .map(|i| {
                    let device = rs2!(rs2_create_device(list.as_ptr(), i))?;
                    NonNull::new(device)
                        .map(Device::from)
                        .context("librealsense returned no device")
                })
                .collect()
        })();
        // SAFETY: the list came from rs2_query_devices and is deleted once; the devices made
        // from it stay valid.
        unsafe { sys::rs2_delete_device_list(list.as_ptr()) };
        devices
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        // SAFETY: the context came from rs2_create_context; the pipeline that used it is gone.
        unsafe { sys::rs2_delete_context(self.0.as_ptr()) }
    }
}

/// One stream the pipeline is to deliver; 0 for a size or rate means any.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamRequest {
    pub kind: Rs2StreamKind,
    pub format: Rs2Format,
    pub width: u32,
    pub height: u32,
    pub fps: u32,
}

/// Which device the pipeline opens.
#[derive(Debug, Clone, Copy)]
pub enum DeviceRequest<'a> {
    /// The connected device with this serial number.
    Serial(&'a str),
    /// A recording, played back in a loop and not in real time: every frame is delivered, as
    /// fast as it is asked for.
    Bag(&'a Path),
}

/// A started pipeline streaming the requested streams; stopped and deleted on drop, before its
/// context.
pub struct Pipeline {
    pipeline: NonNull<sys::rs2_pipeline>,
    config: NonNull<sys::rs2_config>,
    /// A recording's playback device, paused before the pipeline stops (see the drop).
    playback: Option<NonNull<sys::rs2_device>>,
    _context: Context,
}

// SAFETY: librealsense's pipeline, config and context are heap objects synchronised inside the
// library and not bound to the thread that made them; the camera uses the pipeline from one
// thread at a time (the service holds its source behind a mutex).
unsafe impl Send for Pipeline {}

/// Why `Pipeline::start` did not start.
pub enum StartError {
    /// The request cannot be met (librealsense's reason): no profile of the device matches the
    /// requested streams, or the device or recording cannot be opened.
    Unresolvable(anyhow::Error),
    /// Anything else.
    Failed(anyhow::Error),
}

impl From<anyhow::Error> for StartError {
    fn from(e: anyhow::Error) -> Self {
        StartError::Failed(e)
    }
}

impl Pipeline {
    /// Starts `streams` on `device`; returns the pipeline and its active profile.
    pub fn start(
        context: Context,
        device: DeviceRequest,
        streams: &[StreamRequest],
    ) -> Result<(Self, PipelineProfile), StartError> {
        let config =
            NonNull::new(rs2!(rs2_create_config())?).context("librealsense returned no config")?;
        let pipeline = rs2!(rs2_create_pipeline(context.0.as_ptr()))
            .and_then(|p| NonNull::new(p).context("librealsense returned no pipeline"));
        let pipeline = match pipeline {
            Ok(pipeline) => pipeline,
            Err(e) => {
                // SAFETY: made above, deleted once.
                unsafe { sys::rs2_delete_config(config.as_ptr()) };
                return Err(e.into());
            }
        };
        // From here on the pipeline's drop frees them, also on an early return.
        let mut this = Self {
            pipeline,
            config,
            playback: None,
            _context: context,
        };
        let profile = this.configure_and_start(device, streams)?;
        Ok((this, profile))
    }

    fn configure_and_start(
        &mut self,
        device: DeviceRequest,
        streams: &[StreamRequest],
    ) -> Result<PipelineProfile, StartError> {
        let config = self.config.as_ptr();
        match device {
            DeviceRequest::Serial(serial) => {
                let serial = CString::new(serial).context("serial number")?;
                rs2!(rs2_config_enable_device(config, serial.as_ptr()))?;
            }
            DeviceRequest::Bag(path) => {
                let file =
                    CString::new(path.as_os_str().as_encoded_bytes()).context("recording path")?;
                rs2!(rs2_config_enable_device_from_file_repeat_option(
                    config,
                    file.as_ptr(),
                    1
                ))?;
            }
        }
        for s in streams {
            rs2!(rs2_config_enable_stream(
                config,
                s.kind as sys::rs2_stream,
                -1,
                s.width as i32,
                s.height as i32,
                s.format as sys::rs2_format,
                s.fps as i32
            ))?;
        }
        if rs2!(rs2_config_can_resolve(config, self.pipeline.as_ptr()))? == 0 {
            // Resolving again says why.
            let why = match rs2!(rs2_config_resolve(config, self.pipeline.as_ptr())) {
                Err(e) => e,
                Ok(profile) => {
                    // SAFETY: a profile from rs2_config_resolve, deleted once.
                    unsafe { sys::rs2_delete_pipeline_profile(profile) };
                    anyhow::anyhow!("librealsense cannot resolve the request")
                }
            };
            return Err(StartError::Unresolvable(why));
        }
        let profile = rs2!(rs2_pipeline_start_with_config(
            self.pipeline.as_ptr(),
            config
        ))?;
        let profile = NonNull::new(profile).context("librealsense returned no profile")?;
        if let DeviceRequest::Bag(_) = device {
            let set = (|| {
                let device = rs2!(rs2_pipeline_profile_get_device(profile.as_ptr()))?;
                let device = NonNull::new(device).context("the profile has no device")?;
                // From here on the pipeline's drop deletes the handle.
                self.playback = Some(device);
                let playback = rs2!(rs2_is_device_extendable_to(
                    device.as_ptr(),
                    sys::rs2_extension_RS2_EXTENSION_PLAYBACK
                ))?;
                anyhow::ensure!(playback != 0, "the recording opened as no playback device");
                rs2!(rs2_playback_device_set_real_time(device.as_ptr(), 0))
            })();
            if let Err(e) = set {
                // SAFETY: the profile came from the start above and is not used again.
                unsafe { sys::rs2_delete_pipeline_profile(profile.as_ptr()) };
                return Err(e.context("setting playback to non-real-time").into());
            }
        }
        // realsense-rust reads the device and streams and deletes the profile.
        Ok(PipelineProfile::try_from(profile)?)
    }

    /// The next frameset, or `None` when none came within `timeout`.
    pub fn wait(&mut self, timeout: Duration) -> anyhow::Result<Option<CompositeFrame>> {
        let mut frame = null_mut::<sys::rs2_frame>();
        let millis = u32::try_from(timeout.as_millis()).unwrap_or(u32::MAX);
        let got = rs2!(rs2_pipeline_try_wait_for_frames(
            self.pipeline.as_ptr(),
            &mut frame,
            millis
        ))?;
        Ok((got != 0)
            .then(|| NonNull::new(frame))
            .flatten()
            .map(CompositeFrame::from))
    }
}

impl Pipeline {
    /// Brings a non-real-time playback to rest before its pipeline stops. Its reader thread
    /// waits inside the pipeline's frame callback while the pipeline's queue is full, and
    /// stopping or deleting the pipeline under it frees what the callback then touches
    /// (valgrind of the camera's tests: an invalid read in `frame_callback::on_frame` of a
    /// block `rs2_delete_pipeline` freed; 4 runs in 60 crashed). The pause is handed to that
    /// reader thread, which takes it only once its callback has delivered: so one thread asks
    /// for the pause while this one drains the queue, until the pause has been taken.
    fn quiesce_playback(&mut self, device: NonNull<sys::rs2_device>) {
        struct Playback(NonNull<sys::rs2_device>);
        // SAFETY: librealsense's devices are synchronised inside the library; the handle
        // outlives the thread (joined below, before the drop deletes it).
        unsafe impl Send for Playback {}
        let playback = Playback(device);
        let pausing = std::thread::spawn(move || {
            let playback = playback;
            rs2!(rs2_playback_device_pause(playback.0.as_ptr()))
        });
        while !pausing.is_finished() {
            if let Err(e) = self.wait(Duration::from_millis(5)) {
                tracing::warn!("draining the RealSense playback before it stops: {e:#}");
                break;
            }
        }
        if let Ok(Err(e)) = pausing.join() {
            tracing::warn!("pausing the RealSense playback before it stops: {e:#}");
        }
    }
}

impl Drop for Pipeline {
    fn drop(&mut self) {
        if let Some(device) = self.playback {
            self.quiesce_playback(device);
        }
        // SAFETY: all came from their constructors and are deleted once. Stopping a pipeline
        // that never started reports an error, which is of no interest here.
        unsafe {
            let mut err = null_mut::<sys::rs2_error>();
            sys::rs2_pipeline_stop(self.pipeline.as_ptr(), &mut err);
            if !err.is_null() {
                sys::rs2_free_error(err);
            }
            sys::rs2_delete_pipeline(self.pipeline.as_ptr());
            sys::rs2_delete_config(self.config.as_ptr());
            if let Some(device) = self.playback {
                sys::rs2_delete_device(device.as_ptr());
            }
        }
    }
}
