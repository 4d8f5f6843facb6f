//! `renderloc match IMG1 IMG2 [--matcher lighterglue|mnn] [--max-keypoints N] [--backbone PATH]
//! [--lighterglue PATH] --out matches.txt [--viz matches.png]`: learned matching of two images.
//!
//! `matches.txt`: one match per line, `x0 y0 x1 y1 score`, COLMAP pixels of the original images.
//! Models default to `xfeat_backbone.onnx` / `xfeat_lighterglue.onnx` found by
//! `renderloc::features::find_model` ($RENDERLOC_MODELS, else ./models, else beside the binary).

use std::path::PathBuf;

// fields are read only with the `learned` feature
#[allow(dead_code)]
#[derive(clap::Args)]
pub struct Args {
    /// First image (PNG / JPEG).
    img0: PathBuf,
    /// Second image.
    img1: PathBuf,
    /// Matcher: lighterglue or mnn (mutual nearest neighbour, cosine > 0.82).
    #[arg(long, default_value = "lighterglue")]
    matcher: String,
    /// Keypoints per image.
    #[arg(long, default_value_t = 1024)]
    max_keypoints: usize,
    /// Longer image side above which images are downscaled first.
    #[arg(long, default_value_t = 1600)]
    max_image_side: u32,
    /// XFeat backbone ONNX (default: xfeat_backbone.onnx in the model directory).
    #[arg(long)]
    backbone: Option<PathBuf>,
    /// LighterGlue ONNX (default: xfeat_lighterglue.onnx in the model directory).
    #[arg(long)]
    lighterglue: Option<PathBuf>,
    /// tract threads.
    #[arg(long, default_value_t = 2)]
    threads: usize,
    /// Output text file (default: standard output).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Picture of both images with the matches (PNG).
    #[arg(long)]
    viz: Option<PathBuf>,
}

#[cfg(not(feature = "learned"))]
pub fn run(_a: Args) -> renderloc::Result<()> {
    Err(renderloc::Error::Unsupported("renderloc was built without the `learned` feature (tract)".into()))
}

#[cfg(feature = "learned")]
pub fn run(a: Args) -> renderloc::Result<()> {
    use renderloc::features::image::load_rgb;
    use renderloc::features::{
        find_model, viz, Extractor, LighterGlue, LighterGlueOptions, Matcher, MutualNearest, XFeat, XFeatOptions,
        BACKBONE_FILE, LIGHTERGLUE_FILE,
    };
    use renderloc::Error;
    use std::io::Write;
    use std::time::Instant;

    let mut matcher: Box<dyn Matcher> = match a.matcher.as_str() {
        "lighterglue" => {
            let p = match &a.lighterglue {
                Some(p) => p.clone(),
                None => find_model(LIGHTERGLUE_FILE)?,
            };
            Box::new(LighterGlue::new(&p, LighterGlueOptions { threads: a.threads, ..Default::default() })?)
        }
        "mnn" => Box::new(MutualNearest::default()),
        o => return Err(Error::invalid(format!("--matcher {o}: lighterglue or mnn"))),
    };
    let bb = match &a.backbone {
        Some(p) => p.clone(),
        None => find_model(BACKBONE_FILE)?,
    };
    let opts = XFeatOptions {
        max_keypoints: a.max_keypoints,
        max_image_side: a.max_image_side,
        threads: a.threads,
        ..Default::default()
    };
    let mut xf = XFeat::new(&bb, opts)?;
    let i0 = load_rgb(&a.img0)?;
    let i1 = load_rgb(&a.img1)?;
    let t = Instant::now();
    let f0 = xf.extract(&i0.view()?)?;
    let f1 = xf.extract(&i1.view()?)?;
    let t_ext = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let m = matcher.match_pair(&f0, &f1)?;
    let t_match = t.elapsed().as_secs_f64() * 1e3;
    let mut text = String::with_capacity(m.len() * 48);
    for mm in &m {
        let (p, q) = (f0.keypoints[mm.i0 as usize], f1.keypoints[mm.i1 as usize]);
        text.push_str(&format!("{:.3} {:.3} {:.3} {:.3} {:.4}\n", p[0], p[1], q[0], q[1], mm.score));
    }
    match &a.out {
        Some(p) => std::fs::write(p, text).map_err(|e| Error::io(p, e))?,
        None => std::io::stdout().write_all(text.as_bytes()).map_err(|e| Error::io("<stdout>", e))?,
    }
    if let Some(p) = &a.viz {
        viz::draw_matches(&i0.view()?, &f0.keypoints, &i1.view()?, &f1.keypoints, &m)?.save_png(p)?;
    }
    eprintln!(
        "keypoints {} / {}, {} matches ({}); extraction {:.0} ms (incl. model optimisation), matching {:.0} ms",
        f0.len(),
        f1.len(),
        m.len(),
        a.matcher,
        t_ext,
        t_match
    );
    Ok(())
}
