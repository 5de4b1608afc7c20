//! What every plot of the `vap` command shares: the bundled font.

/// The plots' font, DejaVu Sans 2.37, bundled (`assets/fonts/`, with its licence,
/// `LICENSE-DejaVu.txt`): plotters draws text with it in pure Rust (its `ab_glyph`
/// feature), so no system font, fontconfig or FreeType is needed to build or to plot.
static PLOT_FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// Registers [`PLOT_FONT`] as plotters' `sans-serif` (the family the plots name), once.
pub fn register_plot_font() -> anyhow::Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED.get_or_init(|| {
        plotters::style::register_font("sans-serif", plotters::style::FontStyle::Normal, PLOT_FONT).is_ok()
    });
    anyhow::ensure!(ok, "the bundled plot font (DejaVuSans.ttf) is not a font plotters can read");
    Ok(())
}
