//! Where the detector runs on a frame and which of its answers count: the best answer over the
//! ROIs the controller planned, the second look at a search's find, the look where the
//! detector's proposal points, and the two gates on answers no LED pixels confirm.

use crate::capture::convert::Pixels;
use crate::control::{sliding_windows, ControlError, Controller, ControllerParams};
use crate::detect::Detector;
use crate::pipeline::proposals::{self, ProposalParams};
use crate::ptz::ZoomTable;
use crate::types::{Detection, PtzPose, Roi};

/// The LED-colour candidates a whole-image search looks at besides its windows: as many as a
/// few search frames of the appliance would (`[controller] search_budget` 2 gives one a frame).
const IMAGE_PROPOSALS: usize = 8;

/// The marker in a whole image, as `ptzloc detect` looks: an image of at most `p.roi_px` a side
/// is one ROI; a larger one is searched as the appliance searches a frame: the best
/// [`IMAGE_PROPOSALS`] LED-colour candidates of `props` ([`proposals::led_blobs`]) in their own
/// ROIs and every sliding window, then the second look at a window's find; when none of those
/// counts, the look where the detector's proposal points.
pub fn search_image(
    det: &mut dyn Detector,
    image: &Pixels,
    p: &ControllerParams,
    props: &ProposalParams,
) -> Result<Option<Detection>, ControlError> {
    let (w, h) = image.dimensions();
    let c = Controller::new(*p, ZoomTable::paper(), w, h)?;
    let candidates = || -> Vec<Roi> {
        proposals::led_blobs(image, props)
            .iter()
            .take(IMAGE_PROPOSALS)
            .filter_map(|q| c.look_around(q.u, q.v, q.radius_px))
            .collect()
    };
    if w <= p.roi_px && h <= p.roi_px {
        return Ok(detect_in_one_roi(det, image, &c, candidates));
    }
    let windows = sliding_windows(w, h, p.roi_px, p.window_overlap_px);
    if let Some(d) = search_budgeted(det, image, &candidates(), &windows, &c, None).detection {
        return Ok(Some(d));
    }
    let confirms = (det.confirms(), det.unconfirmed_threshold());
    Ok(look_where_proposed(det, image, &c, &|d| {
        kept(d, true, confirms, &c, None)
    }))
}

/// The look where the detector's [`Detector::propose`] over the whole frame points (in RGB:
/// only when nothing else found the marker), the answer kept when `keep` accepts it.
fn look_where_proposed(
    det: &mut dyn Detector,
    image: &Pixels,
    c: &Controller,
    keep: &dyn Fn(&Detection) -> bool,
) -> Option<Detection> {
    let roi = c.look_at(&det.propose(&image.rgb())?)?;
    best_in_rois(det, image, &[roi], keep)
}

/// An image of one ROI, looked at as the tracking would look next: when the detector's answer
/// is a ring small enough that the tracking ROI for it ([`Controller::look_at`]) is under two
/// thirds of the image, the detector looks again in that ROI, where the ring is larger in the
/// network's input, and that answer is kept when it counts ([`kept`] with no pose: no track
/// vouches here, so an answer no LED pixels confirm needs a sure network). When neither look
/// counts, the ROIs of the LED-colour `candidates` (found only then).
fn detect_in_one_roi(
    det: &mut dyn Detector,
    image: &Pixels,
    c: &Controller,
    candidates: impl FnOnce() -> Vec<Roi>,
) -> Option<Detection> {
    let (w, h) = image.dimensions();
    let confirms = (det.confirms(), det.unconfirmed_threshold());
    let keep = |d: &Detection| kept(d, false, confirms, c, None);
    let first = best_in_rois(det, image, &[Roi { x: 0, y: 0, w, h }], &|_| true);
    let closer = first
        .as_ref()
        .and_then(|f| c.look_at(f))
        .filter(|r| 3 * r.w.max(r.h) < 2 * w.max(h))
        .and_then(|r| best_in_rois(det, image, &[r], &keep));
    closer
        .or(first.filter(keep))
        .or_else(|| best_in_rois(det, image, &candidates(), &keep))
}

/// Runs the detector over each ROI and keeps the best-scoring answer, in frame pixels.
pub fn detect_in_rois(det: &mut dyn Detector, image: &Pixels, rois: &[Roi]) -> Option<Detection> {
    best_in_rois(det, image, rois, &|_| true)
}

/// [`detect_in_rois`], then, when the search's windows found the marker, a second look in the
/// ROI [`Controller::second_look`] gives (kept when it finds the marker there too). When they
/// found nothing, the detector's [`Detector::propose`] over the whole frame names where to look,
/// and the detector itself must find the marker in that ROI ([`Controller::look_at`]): a flat
/// ring at zoom 0 is ~1 px thick in a window's network input, and a few times that in its own.
/// An answer no LED pixels confirm ([`Detection::confirmed`]) does not count while searching
/// with `acquire_needs_fit` and a detector that [`confirms`](Detector::confirms), nor while
/// tracking at `pose` when its size is off the track's ([`Controller::size_plausible`]).
pub fn detect_with_second_look(
    det: &mut dyn Detector,
    image: &Pixels,
    rois: &[Roi],
    controller: &Controller,
    pose: Option<&PtzPose>,
) -> Option<Detection> {
    // Several ROIs: the search's windows (also while tracking, when the marker's predicted
    // direction falls outside the frame).
    let searching = rois.len() >= 2;
    let confirms = (det.confirms(), det.unconfirmed_threshold());
    let keep = |d: &Detection| kept(d, searching, confirms, controller, pose);
    let Some(first) = best_in_rois(det, image, rois, &keep) else {
        if !searching {
            return None;
        }
        // Only in the full search (`search_budget = 0`).
        return look_where_proposed(det, image, controller, &keep);
    };
    match controller.second_look(&first, rois) {
        Some(roi) => best_in_rois(det, image, &[roi], &keep).or(Some(first)),
        None => Some(first),
    }
}

/// Whether an answer counts. While searching with `acquire_needs_fit` and a detector that
/// confirms, only one the LED pixels confirm. Otherwise one no LED pixels confirm must have
/// about the size the track expects at `pose`, and when there is no track to vouch for it (a
/// search, or no pose: `ptzloc detect`), a score of at least `sure` (the detector's
/// [`unconfirmed_threshold`](Detector::unconfirmed_threshold)).
fn kept(
    d: &Detection,
    searching: bool,
    (confirms, sure): (bool, f64),
    controller: &Controller,
    pose: Option<&PtzPose>,
) -> bool {
    let needs_fit = searching && controller.params().acquire_needs_fit && confirms;
    let tracked = !searching && pose.is_some();
    d.confirmed()
        || (!needs_fit
            && (tracked || d.score >= sure)
            && pose.is_none_or(|p| controller.size_plausible(d.ellipse.diameter(), p)))
}

/// What one budgeted search frame looked at and found.
#[derive(Debug, Clone)]
pub struct SearchLook {
    pub detection: Option<Detection>,
    /// Every ROI the detector ran on, in order: the proposals', the windows', a second look.
    pub looked: Vec<Roi>,
    /// Indexes into the proposals of those where nothing that counts was found.
    pub rejected: Vec<usize>,
}

/// A search frame on a budget: the detector on the `proposals`' ROIs and on the `windows`
/// given (the caller chose how many of each), the best answer that counts kept; one found in a
/// window gets the second look [`Controller::second_look`] gives, as the full search does.
pub fn search_budgeted(
    det: &mut dyn Detector,
    image: &Pixels,
    proposals: &[Roi],
    windows: &[Roi],
    controller: &Controller,
    pose: Option<&PtzPose>,
) -> SearchLook {
    let confirms = (det.confirms(), det.unconfirmed_threshold());
    let keep = |d: &Detection| kept(d, true, confirms, controller, pose);
    let mut rejected = Vec::new();
    // The best answer and the window it was found in (None: a proposal's ROI).
    let mut best: Option<(Detection, Option<Roi>)> = None;
    for (i, roi) in proposals.iter().chain(windows).enumerate() {
        match best_in_rois(det, image, std::slice::from_ref(roi), &keep) {
            Some(d) if best.as_ref().is_none_or(|(b, _)| d.score > b.score) => {
                best = Some((d, (i >= proposals.len()).then_some(*roi)));
            }
            Some(_) => {}
            None if i < proposals.len() => rejected.push(i),
            None => {}
        }
    }
    let mut looked: Vec<Roi> = proposals.iter().chain(windows).copied().collect();
    let detection = best.map(|(first, window)| {
        // Found in a window: a second look where the ring's own size asks for a much smaller
        // ROI (a proposal's ROI is already that).
        let side = |r: &Roi| r.w.max(r.h);
        let second = window.and_then(|w| {
            controller
                .look_at(&first)
                .filter(|r| 3 * side(r) < 2 * side(&w))
        });
        match second {
            Some(roi) => {
                looked.push(roi);
                best_in_rois(det, image, &[roi], &keep).unwrap_or(first)
            }
            None => first,
        }
    });
    SearchLook {
        detection,
        looked,
        rejected,
    }
}

/// The best-scoring answer over `rois` that `keep` accepts (given in frame pixels).
fn best_in_rois(
    det: &mut dyn Detector,
    image: &Pixels,
    rois: &[Roi],
    keep: &dyn Fn(&Detection) -> bool,
) -> Option<Detection> {
    let mut best: Option<Detection> = None;
    for roi in rois {
        let crop = image.crop(roi);
        let Some(d) = det.detect(&crop) else {
            continue;
        };
        let d = d.translated(roi.x as f64, roi.y as f64);
        if keep(&d) && best.is_none_or(|b| d.score > b.score) {
            best = Some(d);
        }
    }
    best
}

#[cfg(test)]
mod tests;
