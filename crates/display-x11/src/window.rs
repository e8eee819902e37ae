//! The borderless full-screen window that shows pattern pictures.
//!
//! One window covers the chosen output exactly. Pictures go to the server
//! as 24-bit TrueColor images at the output's native size, through the
//! calibration table and nothing else. With the Present extension each
//! picture is drawn into an off-screen pixmap and presented at the next
//! vertical blank; the completion event carries the flip's time and frame
//! counter. Without Present (or when configured so) the picture is drawn
//! straight into the window and a round trip to the server confirms that it
//! was processed. Either way the display then waits the configured settle
//! frames on the rig's clock before it reports the picture as steady.

use crate::lut::CalibrationLut;
use crate::output::{list_outputs, select_output, ExpectedMode, OutputInfo, OutputSelector};
use crate::pixels::PixelFormat;
use devices::{Clock, Display, DisplayError, DisplayInfo, OnScreen, Picture};
use std::sync::Arc;
use std::time::{Duration, Instant};
use x11rb::connection::{Connection, RequestConnection};
use x11rb::protocol::present::{self, ConnectionExt as _};
use x11rb::protocol::randr::ConnectionExt as _;
use x11rb::protocol::xproto::{
    AtomEnum, ColormapAlloc, ConfigureWindowAux, ConnectionExt as _, CreateGCAux, CreateWindowAux,
    EventMask, ImageFormat, PropMode, Rectangle, Screen, StackMode, WindowClass,
};
use x11rb::protocol::Event;
use x11rb::rust_connection::RustConnection;
use x11rb::wrapper::ConnectionExt as _;

/// How the display learns that a picture is on screen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SyncMethod {
    /// Present where the server has it, else a round trip.
    Auto,
    /// Present only; opening fails without it.
    Present,
    /// Draw into the window, then a round trip (`GetInputFocus`).
    RoundTrip,
}

/// How the window is made full-screen.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WindowMode {
    /// Override-redirect: no window manager touches it (the default).
    OverrideRedirect,
    /// A managed window asking for `_NET_WM_STATE_FULLSCREEN` without
    /// decorations, for desktops where override-redirect windows misbehave.
    ManagedFullscreen,
}

/// Configuration of the window backend.
#[derive(Clone, Debug)]
pub struct X11DisplayConfig {
    /// X display name (`:0`); `None` uses `$DISPLAY`.
    pub display: Option<String>,
    /// Which output the monitor is on.
    pub output: OutputSelector,
    /// The mode the output must run, checked when opening.
    pub expected_mode: Option<ExpectedMode>,
    /// Frames to wait after the flip before the picture counts as steady.
    pub settle_frames: u32,
    /// Frames of black shown before each new picture; 0 for none.
    pub black_between_frames: u32,
    /// Calibration table applied to every picture (identity when the
    /// patterns were drawn through it already).
    pub lut: CalibrationLut,
    /// Presentation synchronisation.
    pub sync: SyncMethod,
    /// Full-screen method.
    pub window_mode: WindowMode,
    /// Refresh rate used for frame times when the server reports none.
    pub fallback_refresh_hz: f64,
    /// How long to wait for the server to confirm a presentation.
    pub present_timeout: Duration,
    /// Set the CRTC's gamma ramp to identity when it is not (otherwise a
    /// non-identity ramp is an error: colour management in the way).
    pub reset_crtc_gamma: bool,
}

impl Default for X11DisplayConfig {
    fn default() -> Self {
        X11DisplayConfig {
            display: None,
            output: OutputSelector::default(),
            expected_mode: None,
            settle_frames: 2,
            black_between_frames: 0,
            lut: CalibrationLut::identity(),
            sync: SyncMethod::Auto,
            window_mode: WindowMode::OverrideRedirect,
            fallback_refresh_hz: 60.0,
            present_timeout: Duration::from_secs(2),
            reset_crtc_gamma: true,
        }
    }
}

/// How the last picture reached the screen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PresentMethod {
    /// A Present completion: server time of the flip (microseconds,
    /// CLOCK_MONOTONIC) and its frame counter.
    Present {
        /// Unadjusted system time of the flip, in microseconds.
        ust_us: u64,
        /// Media stream counter (frame number) of the flip.
        msc: u64,
    },
    /// A round trip after drawing; the server has processed the picture.
    RoundTrip,
}

/// Report on the last presentation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Presentation {
    /// How it was synchronised.
    pub method: PresentMethod,
    /// Real time from the first request to the confirmation.
    pub latency: Duration,
    /// When it was confirmed and when it was steady, on the rig's clock.
    pub on_screen: OnScreen,
}

struct PresentState {
    pixmaps: [u32; 2],
    idle: [bool; 2],
    next: usize,
    serial: u32,
}

/// A borderless full-screen window on one output of an X server.
pub struct X11Display {
    conn: RustConnection,
    window: u32,
    gc: u32,
    format: PixelFormat,
    output: OutputInfo,
    info: DisplayInfo,
    present: Option<PresentState>,
    clock: Arc<dyn Clock>,
    config: X11DisplayConfig,
    last: Option<Presentation>,
    black_shown: bool,
}

fn backend(what: &str, err: impl std::fmt::Display) -> DisplayError {
    DisplayError::Backend(format!("X11 {what}: {err}"))
}

impl X11Display {
    /// Connects, finds the output, checks its mode, and maps the window.
    pub fn open(
        config: X11DisplayConfig,
        clock: Arc<dyn Clock>,
    ) -> Result<X11Display, DisplayError> {
        let name = config.display.clone();
        let (conn, screen_num) = x11rb::connect(name.as_deref()).map_err(|e| {
            DisplayError::Backend(format!(
                "cannot connect to X display `{}`: {e} (is the X server running, is DISPLAY set?)",
                name.clone()
                    .or_else(|| std::env::var("DISPLAY").ok())
                    .unwrap_or_default()
            ))
        })?;
        let screen = conn.setup().roots[screen_num].clone();
        let format = PixelFormat::for_screen(conn.setup(), &screen)?;
        let outputs = list_outputs(&conn, &screen);
        let output = select_output(&outputs, &config.output)?;
        if let Some(expected) = &config.expected_mode {
            output.check_mode(expected)?;
        }
        if config.fallback_refresh_hz.is_nan() || config.fallback_refresh_hz <= 0.0 {
            return Err(DisplayError::Backend(format!(
                "fallback_refresh_hz must be positive, got {}",
                config.fallback_refresh_hz
            )));
        }
        let refresh_hz = output
            .refresh_hz
            .or(config.expected_mode.and_then(|m| m.refresh_hz))
            .unwrap_or(config.fallback_refresh_hz);
        check_gamma(&conn, &output, config.reset_crtc_gamma)?;

        let cursor = invisible_cursor(&conn, screen.root)?;
        let window = create_window(&conn, &screen, &output, &format, cursor, config.window_mode)?;
        let gc = conn.generate_id().map_err(|e| backend("id", e))?;
        conn.create_gc(gc, window, &CreateGCAux::new().graphics_exposures(0))
            .map_err(|e| backend("gc", e))?;

        let present = match config.sync {
            SyncMethod::RoundTrip => None,
            SyncMethod::Auto | SyncMethod::Present => {
                match setup_present(&conn, window, &output, format.depth) {
                    Ok(p) => Some(p),
                    Err(why) if config.sync == SyncMethod::Auto => {
                        tracing::info!("Present unavailable ({why}); syncing by round trip");
                        None
                    }
                    Err(why) => return Err(DisplayError::Backend(format!("Present: {why}"))),
                }
            }
        };

        conn.map_window(window).map_err(|e| backend("map", e))?;
        conn.configure_window(
            window,
            &ConfigureWindowAux::new().stack_mode(StackMode::ABOVE),
        )
        .map_err(|e| backend("raise", e))?;
        conn.flush().map_err(|e| backend("flush", e))?;
        wait_mapped(&conn, window, config.present_timeout)?;

        let info = DisplayInfo {
            output: output.name.clone(),
            width: output.width,
            height: output.height,
            refresh_hz,
        };
        tracing::info!(
            output = %output.name,
            mode = %output.mode_string(),
            present = present.is_some(),
            "pattern window open"
        );
        Ok(X11Display {
            conn,
            window,
            gc,
            format,
            output,
            info,
            present,
            clock,
            config,
            last: None,
            black_shown: false,
        })
    }

    /// The output the window covers.
    pub fn output(&self) -> &OutputInfo {
        &self.output
    }

    /// Whether presentation goes through the Present extension.
    pub fn uses_present(&self) -> bool {
        self.present.is_some()
    }

    /// How the last picture reached the screen.
    pub fn last_presentation(&self) -> Option<Presentation> {
        self.last
    }

    /// One frame period at the output's refresh rate.
    pub fn frame_period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.info.refresh_hz)
    }

    /// Puts `picture` on screen and waits for the server's confirmation,
    /// without settle frames.
    fn present_picture(
        &mut self,
        picture: &Picture,
        lut: bool,
    ) -> Result<PresentMethod, DisplayError> {
        let started = Instant::now();
        let identity = CalibrationLut::identity();
        let table = if lut { &self.config.lut } else { &identity };
        let map = |p: [u8; 3]| table.apply(p);
        let stride = self.format.stride(picture.width);
        // Leave room for the PutImage header within the largest request.
        let max_bytes = self
            .conn
            .maximum_request_bytes()
            .saturating_sub(64)
            .max(stride);
        let rows_per_strip = (max_bytes / stride).max(1) as u32;
        match self.present.as_mut() {
            None => {
                put_strips(
                    &self.conn,
                    self.window,
                    self.gc,
                    &self.format,
                    picture,
                    rows_per_strip,
                    map,
                )?;
                self.conn
                    .get_input_focus()
                    .map_err(|e| backend("sync", e))?
                    .reply()
                    .map_err(|e| backend("sync", e))?;
                Ok(PresentMethod::RoundTrip)
            }
            Some(state) => {
                let slot = state.next;
                let deadline = Instant::now() + self.config.present_timeout;
                while !state.idle[slot] {
                    pump_events(&self.conn, state, None, deadline)?;
                }
                let pixmap = state.pixmaps[slot];
                put_strips(
                    &self.conn,
                    pixmap,
                    self.gc,
                    &self.format,
                    picture,
                    rows_per_strip,
                    map,
                )?;
                state.serial = state.serial.wrapping_add(1);
                let serial = state.serial;
                state.idle[slot] = false;
                state.next = 1 - slot;
                self.conn
                    .present_pixmap(
                        self.window,
                        pixmap,
                        serial,
                        0,
                        0,
                        0,
                        0,
                        self.output.crtc.unwrap_or(0),
                        0,
                        0,
                        0,
                        0,
                        0,
                        0,
                        &[],
                    )
                    .map_err(|e| backend("present", e))?;
                self.conn.flush().map_err(|e| backend("flush", e))?;
                let (ust_us, msc) = loop {
                    if let Some(done) = pump_events(&self.conn, state, Some(serial), deadline)? {
                        break done;
                    }
                };
                tracing::trace!(serial, msc, latency = ?started.elapsed(), "presented");
                Ok(PresentMethod::Present { ust_us, msc })
            }
        }
    }

    fn wait_frames(&self, frames: u32) {
        if frames > 0 {
            self.clock.sleep(self.frame_period() * frames);
        }
    }
}

fn put_strips(
    conn: &RustConnection,
    drawable: u32,
    gc: u32,
    format: &PixelFormat,
    picture: &Picture,
    rows_per_strip: u32,
    map: impl Fn([u8; 3]) -> [u8; 3] + Copy,
) -> Result<(), DisplayError> {
    let mut y0 = 0;
    while y0 < picture.height {
        let y1 = (y0 + rows_per_strip).min(picture.height);
        let bytes = format.encode_rows(picture, y0, y1, map);
        conn.put_image(
            ImageFormat::Z_PIXMAP,
            drawable,
            gc,
            picture.width as u16,
            (y1 - y0) as u16,
            0,
            y0 as i16,
            0,
            format.depth,
            &bytes,
        )
        .map_err(|e| backend("put image", e))?;
        y0 = y1;
    }
    Ok(())
}

/// Handles events until `deadline`; returns the completion of `serial` when
/// it arrives (or `None` after an idle event when no serial is awaited).
fn pump_events(
    conn: &RustConnection,
    state: &mut PresentState,
    serial: Option<u32>,
    deadline: Instant,
) -> Result<Option<(u64, u64)>, DisplayError> {
    loop {
        let event = conn.poll_for_event().map_err(|e| backend("events", e))?;
        match event {
            Some(Event::PresentCompleteNotify(ev)) if Some(ev.serial) == serial => {
                return Ok(Some((ev.ust, ev.msc)));
            }
            Some(Event::PresentIdleNotify(ev)) => {
                if let Some(i) = state.pixmaps.iter().position(|&p| p == ev.pixmap) {
                    state.idle[i] = true;
                }
                if serial.is_none() {
                    return Ok(None);
                }
            }
            Some(Event::Error(e)) => return Err(backend("present", format!("{e:?}"))),
            Some(_) => {}
            None => {
                if Instant::now() > deadline {
                    return Err(DisplayError::Backend(
                        "X11 present: the server did not confirm the picture in time".into(),
                    ));
                }
                std::thread::sleep(Duration::from_micros(200));
            }
        }
    }
}

fn setup_present(
    conn: &RustConnection,
    window: u32,
    output: &OutputInfo,
    depth: u8,
) -> Result<PresentState, String> {
    if conn
        .extension_information(present::X11_EXTENSION_NAME)
        .map_err(|e| e.to_string())?
        .is_none()
    {
        return Err("the server has no Present extension".into());
    }
    let version = conn
        .present_query_version(1, 2)
        .map_err(|e| e.to_string())?
        .reply()
        .map_err(|e| e.to_string())?;
    tracing::debug!(
        major = version.major_version,
        minor = version.minor_version,
        "Present"
    );
    let eid = conn.generate_id().map_err(|e| e.to_string())?;
    conn.present_select_input(
        eid,
        window,
        present::EventMask::COMPLETE_NOTIFY | present::EventMask::IDLE_NOTIFY,
    )
    .map_err(|e| e.to_string())?;
    let mut pixmaps = [0u32; 2];
    for p in &mut pixmaps {
        *p = conn.generate_id().map_err(|e| e.to_string())?;
        conn.create_pixmap(depth, *p, window, output.width as u16, output.height as u16)
            .map_err(|e| e.to_string())?;
    }
    conn.sync().map_err(|e| e.to_string())?;
    Ok(PresentState {
        pixmaps,
        idle: [true; 2],
        next: 0,
        serial: 0,
    })
}

/// An invisible cursor: an all-zero 1x1 bitmap as both source and mask.
fn invisible_cursor(conn: &RustConnection, root: u32) -> Result<u32, DisplayError> {
    let bitmap = conn.generate_id().map_err(|e| backend("id", e))?;
    conn.create_pixmap(1, bitmap, root, 1, 1)
        .map_err(|e| backend("pixmap", e))?;
    let bitmap_gc = conn.generate_id().map_err(|e| backend("id", e))?;
    conn.create_gc(bitmap_gc, bitmap, &CreateGCAux::new().foreground(0))
        .map_err(|e| backend("gc", e))?;
    conn.poly_fill_rectangle(
        bitmap,
        bitmap_gc,
        &[Rectangle {
            x: 0,
            y: 0,
            width: 1,
            height: 1,
        }],
    )
    .map_err(|e| backend("fill", e))?;
    let cursor = conn.generate_id().map_err(|e| backend("id", e))?;
    conn.create_cursor(cursor, bitmap, bitmap, 0, 0, 0, 0, 0, 0, 0, 0)
        .map_err(|e| backend("cursor", e))?;
    conn.free_gc(bitmap_gc).map_err(|e| backend("gc", e))?;
    conn.free_pixmap(bitmap).map_err(|e| backend("pixmap", e))?;
    Ok(cursor)
}

/// The borderless pattern window over `output` (not yet mapped).
fn create_window(
    conn: &RustConnection,
    screen: &Screen,
    output: &OutputInfo,
    format: &PixelFormat,
    cursor: u32,
    mode: WindowMode,
) -> Result<u32, DisplayError> {
    let window = conn.generate_id().map_err(|e| backend("id", e))?;
    let mut aux = CreateWindowAux::new()
        .background_pixel(0)
        .border_pixel(0)
        .cursor(cursor)
        .event_mask(EventMask::EXPOSURE | EventMask::STRUCTURE_NOTIFY);
    if mode == WindowMode::OverrideRedirect {
        aux = aux.override_redirect(1);
    }
    if format.visual != screen.root_visual {
        let colormap = conn.generate_id().map_err(|e| backend("id", e))?;
        conn.create_colormap(ColormapAlloc::NONE, colormap, screen.root, format.visual)
            .map_err(|e| backend("colormap", e))?;
        aux = aux.colormap(colormap);
    }
    conn.create_window(
        format.depth,
        window,
        screen.root,
        output.x,
        output.y,
        output.width as u16,
        output.height as u16,
        0,
        WindowClass::INPUT_OUTPUT,
        format.visual,
        &aux,
    )
    .map_err(|e| backend("create window", e))?;
    conn.free_cursor(cursor).map_err(|e| backend("cursor", e))?;
    conn.change_property8(
        PropMode::REPLACE,
        window,
        AtomEnum::WM_NAME,
        AtomEnum::STRING,
        b"hemi pattern display",
    )
    .map_err(|e| backend("property", e))?;
    if mode == WindowMode::ManagedFullscreen {
        set_fullscreen_hints(conn, window)?;
    }
    Ok(window)
}

fn set_fullscreen_hints(conn: &RustConnection, window: u32) -> Result<(), DisplayError> {
    let atom = |name: &[u8]| -> Result<u32, DisplayError> {
        Ok(conn
            .intern_atom(false, name)
            .map_err(|e| backend("atom", e))?
            .reply()
            .map_err(|e| backend("atom", e))?
            .atom)
    };
    let state = atom(b"_NET_WM_STATE")?;
    let fullscreen = atom(b"_NET_WM_STATE_FULLSCREEN")?;
    let motif = atom(b"_MOTIF_WM_HINTS")?;
    conn.change_property32(
        PropMode::REPLACE,
        window,
        state,
        AtomEnum::ATOM,
        &[fullscreen],
    )
    .map_err(|e| backend("property", e))?;
    // Motif hints: flags = decorations, decorations = none.
    conn.change_property32(PropMode::REPLACE, window, motif, motif, &[2, 0, 0, 0, 0])
        .map_err(|e| backend("property", e))?;
    Ok(())
}

fn wait_mapped(conn: &RustConnection, window: u32, timeout: Duration) -> Result<(), DisplayError> {
    let deadline = Instant::now() + timeout;
    loop {
        match conn.poll_for_event().map_err(|e| backend("events", e))? {
            Some(Event::MapNotify(ev)) if ev.window == window => return Ok(()),
            Some(Event::Expose(ev)) if ev.window == window => return Ok(()),
            Some(_) => {}
            None if Instant::now() > deadline => {
                return Err(DisplayError::Backend(
                    "X11: the pattern window was not mapped in time".into(),
                ))
            }
            None => std::thread::sleep(Duration::from_millis(1)),
        }
    }
}

/// A CRTC gamma ramp other than identity would change every level on the
/// way to the monitor.
fn check_gamma(
    conn: &RustConnection,
    output: &OutputInfo,
    reset: bool,
) -> Result<(), DisplayError> {
    let Some(crtc) = output.crtc else {
        return Ok(());
    };
    let ramp = match conn.randr_get_crtc_gamma(crtc).map(|c| c.reply()) {
        Ok(Ok(r)) => r,
        // Servers without gamma support (virtual ones) have nothing to undo.
        _ => return Ok(()),
    };
    let n = ramp.red.len();
    if n < 2 {
        return Ok(());
    }
    let identity: Vec<u16> = (0..n)
        .map(|i| ((i as u64 * 65535) / (n as u64 - 1)) as u16)
        .collect();
    let close = |r: &[u16]| {
        r.iter()
            .zip(&identity)
            .all(|(a, b)| (*a as i32 - *b as i32).abs() <= 256)
    };
    if close(&ramp.red) && close(&ramp.green) && close(&ramp.blue) {
        return Ok(());
    }
    if !reset {
        return Err(DisplayError::Backend(format!(
            "output `{}` has a non-identity gamma ramp (colour management?); \
             reset it or set reset_crtc_gamma",
            output.name
        )));
    }
    tracing::warn!(output = %output.name, "resetting a non-identity CRTC gamma ramp");
    conn.randr_set_crtc_gamma(crtc, &identity, &identity, &identity)
        .map_err(|e| backend("gamma", e))?;
    Ok(())
}

impl Display for X11Display {
    fn info(&self) -> DisplayInfo {
        self.info.clone()
    }

    fn show(&mut self, picture: &Picture) -> Result<OnScreen, DisplayError> {
        if (picture.width, picture.height) != (self.info.width, self.info.height)
            || picture.data.len() != (picture.width as usize * picture.height as usize)
        {
            return Err(DisplayError::WrongSize {
                got: format!(
                    "{}x{} ({} pixels)",
                    picture.width,
                    picture.height,
                    picture.data.len()
                ),
                expected: format!("{}x{}", self.info.width, self.info.height),
            });
        }
        let started = Instant::now();
        if self.config.black_between_frames > 0 && !self.black_shown {
            let black = Picture::black(picture.width, picture.height);
            self.present_picture(&black, false)?;
            self.wait_frames(self.config.black_between_frames);
        }
        // Keep the window above anything that appeared since the last picture.
        self.conn
            .configure_window(
                self.window,
                &ConfigureWindowAux::new().stack_mode(StackMode::ABOVE),
            )
            .map_err(|e| backend("raise", e))?;
        let method = self.present_picture(picture, true)?;
        let flipped_at = self.clock.now();
        self.wait_frames(self.config.settle_frames);
        let on_screen = OnScreen {
            flipped_at,
            steady_at: self.clock.now(),
        };
        self.black_shown = picture
            .data
            .iter()
            .all(|p| self.config.lut.apply(*p) == [0; 3]);
        self.last = Some(Presentation {
            method,
            latency: started.elapsed(),
            on_screen,
        });
        Ok(on_screen)
    }
}

impl Drop for X11Display {
    fn drop(&mut self) {
        if let Some(state) = &self.present {
            for &p in &state.pixmaps {
                let _ = self.conn.free_pixmap(p);
            }
        }
        let _ = self.conn.free_gc(self.gc);
        let _ = self.conn.destroy_window(self.window);
        let _ = self.conn.flush();
    }
}
