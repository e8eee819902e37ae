//! Reading the X framebuffer back as a [`devices::ScreenSource`].
//!
//! Simulated cameras and serial devices learn what the monitor shows from a
//! screen source. [`XScreen`] reads the chosen output's area of the root
//! window with `GetImage`, so what they see is what the window put on the
//! server's framebuffer: the real display path is in the loop. The
//! generation counter rises whenever the read-back content differs from the
//! previous read.

use crate::output::{list_outputs, select_output, OutputInfo, OutputSelector};
use crate::pixels::PixelFormat;
use devices::{DisplayError, Picture, ScreenSource, ScreenState};
use hemi::Side;
use std::sync::{Arc, Mutex};
use x11rb::connection::Connection;
use x11rb::protocol::xproto::{ConnectionExt as _, ImageFormat};
use x11rb::rust_connection::RustConnection;

struct Inner {
    conn: RustConnection,
    root: u32,
    last: Option<ScreenState>,
    // The raw image behind `last`: an unchanged screen is recognised
    // without converting it again.
    last_raw: Vec<u8>,
}

/// The framebuffer of one output of an X server, seen as a monitor on `side`.
pub struct XScreen {
    inner: Mutex<Inner>,
    format: PixelFormat,
    output: OutputInfo,
    side: Mutex<Side>,
}

impl XScreen {
    /// Connects to `display` (`None`: `$DISPLAY`) and watches `output`.
    pub fn open(
        display: Option<&str>,
        output: &OutputSelector,
        side: Side,
    ) -> Result<XScreen, DisplayError> {
        let (conn, screen_num) = x11rb::connect(display).map_err(|e| {
            DisplayError::Backend(format!(
                "cannot connect to X display `{}` to read it back: {e}",
                display
                    .map(str::to_string)
                    .or_else(|| std::env::var("DISPLAY").ok())
                    .unwrap_or_default()
            ))
        })?;
        let screen = conn.setup().roots[screen_num].clone();
        let format = PixelFormat::for_screen(conn.setup(), &screen)?;
        if format.visual != screen.root_visual {
            return Err(DisplayError::Backend(
                "the root window is not 24-bit TrueColor; its framebuffer cannot be read as RGB"
                    .into(),
            ));
        }
        let outputs = list_outputs(&conn, &screen);
        let output = select_output(&outputs, output)?;
        Ok(XScreen {
            inner: Mutex::new(Inner {
                conn,
                root: screen.root,
                last: None,
                last_raw: Vec::new(),
            }),
            format,
            output,
            side: Mutex::new(side),
        })
    }

    /// Says the monitor now stands on `side` (the operator moved it); the
    /// next state reports it, as a new generation.
    pub fn set_side(&self, side: Side) {
        *self.side.lock().unwrap_or_else(|e| e.into_inner()) = side;
    }

    /// The side the monitor stands on.
    pub fn side(&self) -> Side {
        *self.side.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// The output being read.
    pub fn output(&self) -> &OutputInfo {
        &self.output
    }

    /// Reads the output's pixels now.
    pub fn grab(&self) -> Result<Picture, DisplayError> {
        let inner = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        self.grab_locked(&inner)
    }

    fn grab_locked(&self, inner: &Inner) -> Result<Picture, DisplayError> {
        let raw = self.grab_raw(inner)?;
        self.decode(&raw)
    }

    fn decode(&self, raw: &[u8]) -> Result<Picture, DisplayError> {
        self.format
            .decode(self.output.width, self.output.height, raw)
            .map_err(DisplayError::from)
    }

    fn grab_raw(&self, inner: &Inner) -> Result<Vec<u8>, DisplayError> {
        let o = &self.output;
        let reply = inner
            .conn
            .get_image(
                ImageFormat::Z_PIXMAP,
                inner.root,
                o.x,
                o.y,
                o.width as u16,
                o.height as u16,
                !0,
            )
            .map_err(|e| DisplayError::Backend(format!("X11 get image: {e}")))?
            .reply()
            .map_err(|e| DisplayError::Backend(format!("X11 get image: {e}")))?;
        Ok(reply.data)
    }

    /// Reads the framebuffer and updates the generation; errors are returned
    /// here and logged by [`ScreenSource::current`].
    pub fn refresh(&self) -> Result<ScreenState, DisplayError> {
        let mut inner = self.inner.lock().unwrap_or_else(|e| e.into_inner());
        let raw = self.grab_raw(&inner)?;
        let side = self.side();
        if let Some(last) = &inner.last {
            if last.side == side && raw == inner.last_raw {
                return Ok(last.clone());
            }
        }
        let picture = self.decode(&raw)?;
        let state = match &inner.last {
            Some(last) if last.side == side && *last.picture == picture => last.clone(),
            last => ScreenState {
                side,
                picture: Arc::new(picture),
                generation: last.as_ref().map_or(1, |l| l.generation + 1),
                aim: None,
            },
        };
        inner.last = Some(state.clone());
        inner.last_raw = raw;
        Ok(state)
    }
}

impl ScreenSource for XScreen {
    fn current(&self) -> Option<ScreenState> {
        match self.refresh() {
            Ok(s) => Some(s),
            Err(e) => {
                tracing::warn!("reading the X screen back: {e}");
                None
            }
        }
    }
}
