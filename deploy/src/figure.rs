//! Pictures made of rendered frames: a strip of frames at evenly spaced times, and the paper's
//! qualitative figures built from strips, one labelled row per policy (Fig. 6) or one labelled
//! frame per environment variant (Fig. 8's thumbnails).

use anyhow::{bail, Result};
use plotters::prelude::*;
use soil_mujoco::render::Image;

/// `k` frames at evenly spaced times (first and last included), side by side.
pub fn strip(frames: &[Image], k: usize) -> Result<Image> {
    if frames.is_empty() || k == 0 {
        bail!("a strip needs frames (got {}) and k ≥ 1", frames.len());
    }
    let picks: Vec<&Image> = (0..k)
        .map(|j| {
            let i = if k == 1 {
                0
            } else {
                j * (frames.len() - 1) / (k - 1)
            };
            &frames[i]
        })
        .collect();
    Ok(tile(&picks, 1))
}

/// Images of one size side by side in a row, `gap` white pixels between them.
pub fn tile(images: &[&Image], gap: u32) -> Image {
    let (w, h) = (images[0].width, images[0].height);
    let n = images.len() as u32;
    let width = n * w + (n - 1) * gap;
    let mut rgb = vec![255u8; (width * h * 3) as usize];
    for (j, img) in images.iter().enumerate() {
        let x0 = j as u32 * (w + gap);
        for y in 0..h {
            let src = &img.rgb[(y * w * 3) as usize..((y + 1) * w * 3) as usize];
            let at = ((y * width + x0) * 3) as usize;
            rgb[at..at + src.len()].copy_from_slice(src);
        }
    }
    Image {
        width,
        height: h,
        rgb,
    }
}

/// Rows of images (all of one size) under a title, each row with its label at the left.
pub fn labelled_rows(title: &str, rows: &[(String, Image)]) -> Result<Image> {
    if rows.is_empty() {
        bail!("no rows to draw");
    }
    let (w, h) = (rows[0].1.width, rows[0].1.height);
    if rows.iter().any(|(_, i)| (i.width, i.height) != (w, h)) {
        bail!("rows of different sizes");
    }
    crate::plot::ensure_font()?;
    let (label_w, title_h, gap) = (190u32, 44u32, 6u32);
    let width = label_w + w;
    let height = title_h + rows.len() as u32 * (h + gap);
    let mut rgb = vec![255u8; (width * height * 3) as usize];
    for (r, (_, img)) in rows.iter().enumerate() {
        let y0 = title_h + r as u32 * (h + gap);
        for y in 0..h {
            let src = &img.rgb[(y * w * 3) as usize..((y + 1) * w * 3) as usize];
            let at = (((y0 + y) * width + label_w) * 3) as usize;
            rgb[at..at + src.len()].copy_from_slice(src);
        }
    }
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        let font = (crate::plot::FONT, 24).into_font().color(&BLACK);
        root.draw_text(title, &font, (12, 10))?;
        let label = (crate::plot::FONT, 20).into_font().color(&BLACK);
        for (r, (name, _)) in rows.iter().enumerate() {
            let y = (title_h + r as u32 * (h + gap) + h / 2) as i32 - 10;
            root.draw_text(name, &label, (12, y))?;
        }
        root.present()?;
    }
    Ok(Image { width, height, rgb })
}

/// Images of one size side by side, each with its caption above it, under a title.
pub fn captioned_tiles(title: &str, tiles: &[(String, Image)]) -> Result<Image> {
    if tiles.is_empty() {
        bail!("no images to draw");
    }
    crate::plot::ensure_font()?;
    let refs: Vec<&Image> = tiles.iter().map(|(_, i)| i).collect();
    let row = tile(&refs, 4);
    let (title_h, caption_h) = (40u32, 28u32);
    let (width, height) = (row.width, title_h + caption_h + row.height);
    let mut rgb = vec![255u8; (width * height * 3) as usize];
    let at = ((title_h + caption_h) * width * 3) as usize;
    rgb[at..].copy_from_slice(&row.rgb);
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        root.draw_text(
            title,
            &(crate::plot::FONT, 22).into_font().color(&BLACK),
            (8, 8),
        )?;
        let font = (crate::plot::FONT, 16).into_font().color(&BLACK);
        let w = tiles[0].1.width + 4;
        for (j, (caption, _)) in tiles.iter().enumerate() {
            root.draw_text(
                caption,
                &font,
                (j as i32 * w as i32 + 6, title_h as i32 + 4),
            )?;
        }
        root.present()?;
    }
    Ok(Image { width, height, rgb })
}
