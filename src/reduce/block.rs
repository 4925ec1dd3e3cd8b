//! A block of samples of many channels on one stretch of the time axis, in channel-major
//! order with each channel's spike mask: the unit the streamed reduction works on, and the
//! lock-in of a dwell's chop window over every channel of it at once.

use ndarray::{s, Array2};
use rayon::prelude::*;

use std::ops::Range;

use crate::instrument::stream::size_for_overwrite;
use crate::reduce::despike::{spike_mask_within, MaskSpan};
use crate::reduce::lockin::{demodulate_block, harmonics_below_nyquist, FitSpec, LockIn};
use crate::reduce::DwellWindow;

/// Median sample rate (Hz) of a time axis (robust to dropped frames).
pub fn median_rate(times: &[f64]) -> f64 {
    let mut steps: Vec<f64> = times.windows(2).map(|w| w[1] - w[0]).collect();
    if steps.is_empty() {
        return f64::NAN;
    }
    let middle = steps.len() / 2;
    1.0 / *steps.select_nth_unstable_by(middle, f64::total_cmp).1
}

/// Samples `[channels, n]` at `times` `[n]`, with their masks (true = unusable).
#[derive(Debug, Clone, PartialEq)]
pub struct ChannelBlock {
    pub times: Vec<f64>,
    pub data: Array2<f32>,
    pub mask: Array2<bool>,
    /// Each channel's per-sample noise σ over the block (from the spike masking).
    pub sigma: Vec<f64>,
}

impl ChannelBlock {
    /// A channel-major block `[channels, n]` with each channel's spikes masked inside
    /// `spans` (the samples the lock-ins will use; sorted, disjoint). `mask_buffer` is
    /// reused for the mask (its old contents are overwritten).
    pub fn from_channels(
        times: Vec<f64>,
        data: Array2<f32>,
        mut mask_buffer: Vec<bool>,
        spans: &[MaskSpan],
        spike_threshold: f64,
        dilate: usize,
    ) -> ChannelBlock {
        let n = times.len();
        let data = if data.is_standard_layout() { data } else { data.as_standard_layout().into_owned() };
        // Every row's mask is written (in parallel) by the spike masking.
        size_for_overwrite(&mut mask_buffer, data.len());
        let sigma: Vec<f64> = data
            .as_slice()
            .expect("standard layout")
            .par_chunks(n.max(1))
            .zip(mask_buffer.par_chunks_mut(n.max(1)))
            .map(|(row, mask)| spike_mask_within(row, spans, spike_threshold, dilate, mask))
            .collect();
        let mask = Array2::from_shape_vec((data.nrows(), n), mask_buffer).expect("one mask per channel");
        ChannelBlock { times, data, mask, sigma }
    }

    /// Gives back the sample and mask buffers for the next block.
    pub fn into_buffers(self) -> (Vec<f32>, Vec<bool>) {
        (self.data.into_raw_vec_and_offset().0, self.mask.into_raw_vec_and_offset().0)
    }

    /// Each channel's samples, for parallel work over channels.
    pub fn channel_rows(&self) -> rayon::slice::Chunks<'_, f32> {
        self.data.as_slice().expect("standard layout").par_chunks(self.times.len().max(1))
    }

    /// Median sample rate (Hz) from the spacing of the times.
    pub fn sample_rate(&self) -> f64 {
        median_rate(&self.times)
    }

    /// Sample index range of a time interval.
    pub fn span(&self, from: f64, to: f64) -> Range<usize> {
        self.times.partition_point(|&t| t < from)..self.times.partition_point(|&t| t < to)
    }

    /// Lock-in of every channel over `window` placed at `offset` (detector − mapper).
    pub fn lockin(&self, window: &DwellWindow, offset: f64, order: usize, rate: f64) -> Vec<Option<LockIn>> {
        let range = self.span(window.start + offset, window.end + offset);
        let spec = FitSpec {
            omega: window.omega,
            t_on: window.t_on + offset,
            order,
            duty: window.duty,
            harmonics: harmonics_below_nyquist(window.omega, rate),
        };
        demodulate_block(
            &self.times[range.clone()],
            self.data.slice(s![.., range.clone()]),
            Some(self.mask.slice(s![.., range])),
            &spec,
        )
    }
}
