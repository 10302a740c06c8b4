//! The font of the annotated pictures: the bundled DejaVu Sans (assets/,
//! Bitstream Vera licence), so drawing needs no system fonts.

use std::sync::Once;

use plotters::style::FontStyle;

static FONT: Once = Once::new();
const FONT_BYTES: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the bundled font as plotters' `sans-serif` (once per process).
pub(crate) fn register_font() {
    FONT.call_once(|| {
        // The bundled font is a valid TrueType file: registration cannot fail.
        let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT_BYTES);
    });
}
