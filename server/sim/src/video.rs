//! MP4 files of rendered frames: H.264 (Constrained Baseline, yuv420p) by Cisco's OpenH264
//! (the `openh264` crate, built from source), in an MP4 container by the `mp4` crate. No
//! system ffmpeg: the encoder is compiled into the server, and the result plays in browsers
//! and in any player.

use std::io::Cursor;

use bytes::Bytes;
use mp4::{AvcConfig, MediaConfig, Mp4Config, Mp4Sample, Mp4Writer, TrackConfig, TrackType};
use openh264::OpenH264API;
use openh264::encoder::{BitRate, Encoder, EncoderConfig, FrameRate, FrameType, RateControlMode};
use openh264::formats::{RgbSliceU8, YUVBuffer};

use crate::{Frame, MAX_FRAME_SIDE, SimError};

/// Smallest video width and height, pixels (OpenH264 works on 16×16 macroblocks).
pub const MIN_VIDEO_SIDE: u32 = 16;
/// Largest frames per second a video may ask for.
pub const MAX_VIDEO_FPS: u32 = 60;

/// Bits per pixel and frame the encoder aims at: the scenes are flat colours and thin lines,
/// which stay sharp at this rate (about 1 Mbit/s at 480×480 and 30 frames/s).
const BITS_PER_PIXEL: f64 = 0.15;

/// The size and rate of a video; checked by [`VideoFormat::validate`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct VideoFormat {
    /// Width in pixels: even, [`MIN_VIDEO_SIDE`] to [`MAX_FRAME_SIDE`].
    pub width: u32,
    /// Height in pixels: even, [`MIN_VIDEO_SIDE`] to [`MAX_FRAME_SIDE`].
    pub height: u32,
    /// Frames per second of playback, 1 to [`MAX_VIDEO_FPS`].
    pub fps: u32,
}

impl VideoFormat {
    /// Checks the fields; the message names the field and says what fits (yuv420p needs even
    /// sides).
    pub fn validate(&self) -> Result<(), SimError> {
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if !(MIN_VIDEO_SIDE..=MAX_FRAME_SIDE).contains(&v) || v % 2 != 0 {
                return Err(SimError::invalid(
                    field,
                    format!(
                        "a video's {field} must be an even number of pixels from \
                         {MIN_VIDEO_SIDE} to {MAX_FRAME_SIDE} (H.264 in yuv420p), got {v}"
                    ),
                ));
            }
        }
        if !(1..=MAX_VIDEO_FPS).contains(&self.fps) {
            return Err(SimError::invalid(
                "fps",
                format!(
                    "must be 1 to {MAX_VIDEO_FPS} frames per second, got {}",
                    self.fps
                ),
            ));
        }
        Ok(())
    }
}

/// Encodes frames one at a time into an MP4 held in memory.
pub struct Mp4Encoder {
    format: VideoFormat,
    encoder: Encoder,
    yuv: YUVBuffer,
    /// Made at the first frame: the track needs the stream's SPS and PPS.
    writer: Option<Mp4Writer<Cursor<Vec<u8>>>>,
    frames: u64,
}

impl std::fmt::Debug for Mp4Encoder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Mp4Encoder")
            .field("format", &self.format)
            .field("frames", &self.frames)
            .finish_non_exhaustive()
    }
}

fn encoding(e: impl std::fmt::Display) -> SimError {
    SimError::Video(format!("encoding the video: {e}"))
}

/// The NAL units of an Annex B stream piece (split at its `00 00 01` and `00 00 00 01` start
/// codes), without the start codes.
fn nal_units(annex_b: &[u8]) -> Vec<&[u8]> {
    let mut bodies = Vec::new();
    let mut i = 0;
    while i + 3 <= annex_b.len() {
        if annex_b[i..i + 3] == [0, 0, 1] {
            bodies.push(i + 3);
            i += 3;
        } else {
            i += 1;
        }
    }
    let mut out = Vec::with_capacity(bodies.len());
    for (k, &body) in bodies.iter().enumerate() {
        let mut end = bodies.get(k + 1).map_or(annex_b.len(), |&next| next - 3);
        // A four-byte start code's leading zero belongs to it, not to the NAL before.
        while end > body && annex_b[end - 1] == 0 {
            end -= 1;
        }
        if end > body {
            out.push(&annex_b[body..end]);
        }
    }
    out
}

impl Mp4Encoder {
    /// An encoder for `format` (validated).
    pub fn new(format: VideoFormat) -> Result<Self, SimError> {
        format.validate()?;
        let bits = f64::from(format.width) * f64::from(format.height) * f64::from(format.fps);
        let config = EncoderConfig::new()
            .bitrate(BitRate::from_bps((bits * BITS_PER_PIXEL) as u32))
            .max_frame_rate(FrameRate::from_hz(format.fps as f32))
            .rate_control_mode(RateControlMode::Off)
            // Every frame is kept: a video's frame count is the states it was given.
            .skip_frames(false);
        let encoder =
            Encoder::with_api_config(OpenH264API::from_source(), config).map_err(encoding)?;
        Ok(Self {
            format,
            encoder,
            yuv: YUVBuffer::new(format.width as usize, format.height as usize),
            writer: None,
            frames: 0,
        })
    }

    /// Frames encoded so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Adds one frame, which must have the video's size.
    pub fn push(&mut self, frame: &Frame) -> Result<(), SimError> {
        let (w, h) = (self.format.width, self.format.height);
        if frame.width != w || frame.height != h {
            return Err(SimError::invalid(
                "frame",
                format!("is {}×{}, the video is {w}×{h}", frame.width, frame.height),
            ));
        }
        self.yuv
            .read_rgb8(RgbSliceU8::new(&frame.rgb, (w as usize, h as usize)));
        let stream = self.encoder.encode(&self.yuv).map_err(encoding)?;
        let is_sync = matches!(stream.frame_type(), FrameType::IDR | FrameType::I);
        let annex_b = stream.to_vec();
        let (mut sps, mut pps) = (None, None);
        let mut sample = Vec::with_capacity(annex_b.len() + 16);
        for nal in nal_units(&annex_b) {
            match nal[0] & 0x1f {
                7 => sps = Some(nal.to_vec()),
                8 => pps = Some(nal.to_vec()),
                _ => {
                    let len = u32::try_from(nal.len()).map_err(encoding)?;
                    sample.extend_from_slice(&len.to_be_bytes());
                    sample.extend_from_slice(nal);
                }
            }
        }
        if self.writer.is_none() {
            let (Some(seq_param_set), Some(pic_param_set)) = (sps, pps) else {
                return Err(encoding("the first frame carried no SPS and PPS"));
            };
            self.writer = Some(self.start(seq_param_set, pic_param_set)?);
        }
        let writer = self.writer.as_mut().ok_or_else(|| encoding("no writer"))?;
        writer
            .write_sample(
                1,
                &Mp4Sample {
                    start_time: self.frames,
                    duration: 1,
                    rendering_offset: 0,
                    is_sync,
                    bytes: Bytes::from(sample),
                },
            )
            .map_err(encoding)?;
        self.frames += 1;
        Ok(())
    }

    fn start(&self, sps: Vec<u8>, pps: Vec<u8>) -> Result<Mp4Writer<Cursor<Vec<u8>>>, SimError> {
        let config = Mp4Config {
            major_brand: "isom".parse().map_err(encoding)?,
            minor_version: 512,
            compatible_brands: ["isom", "iso2", "avc1", "mp41"]
                .iter()
                .map(|b| b.parse())
                .collect::<Result<_, _>>()
                .map_err(encoding)?,
            timescale: 1000,
        };
        let mut writer =
            Mp4Writer::write_start(Cursor::new(Vec::new()), &config).map_err(encoding)?;
        writer
            .add_track(&TrackConfig {
                track_type: TrackType::Video,
                // One tick per frame.
                timescale: self.format.fps,
                language: "und".to_owned(),
                media_conf: MediaConfig::AvcConfig(AvcConfig {
                    width: u16::try_from(self.format.width).map_err(encoding)?,
                    height: u16::try_from(self.format.height).map_err(encoding)?,
                    seq_param_set: sps,
                    pic_param_set: pps,
                }),
            })
            .map_err(encoding)?;
        Ok(writer)
    }

    /// The MP4 file. Errors when no frame was pushed (an MP4 needs one).
    pub fn finish(self) -> Result<Vec<u8>, SimError> {
        let mut writer = self
            .writer
            .ok_or_else(|| SimError::Video("a video needs at least one frame".to_owned()))?;
        writer.write_end().map_err(encoding)?;
        Ok(writer.into_writer().into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn annex_b_splits_at_three_and_four_byte_start_codes() {
        let s = [
            0, 0, 0, 1, 0x67, 1, 2, 0, 0, 1, 0x68, 3, 0, 0, 0, 1, 0x65, 4, 5,
        ];
        let nals = nal_units(&s);
        assert_eq!(
            nals,
            vec![&[0x67, 1, 2][..], &[0x68, 3][..], &[0x65, 4, 5][..]]
        );
    }

    #[test]
    fn odd_or_tiny_sizes_and_bad_rates_are_refused() {
        let ok = VideoFormat {
            width: 480,
            height: 480,
            fps: 30,
        };
        assert!(ok.validate().is_ok());
        for bad in [
            VideoFormat { width: 481, ..ok },
            VideoFormat { height: 8, ..ok },
            VideoFormat { width: 2048, ..ok },
            VideoFormat { fps: 0, ..ok },
            VideoFormat { fps: 61, ..ok },
        ] {
            assert!(bad.validate().is_err(), "{bad:?}");
        }
    }

    #[test]
    fn frames_become_an_mp4_with_one_sample_each() -> Result<(), Box<dyn std::error::Error>> {
        let format = VideoFormat {
            width: 64,
            height: 48,
            fps: 10,
        };
        let mut enc = Mp4Encoder::new(format)?;
        for k in 0..25u8 {
            let rgb = (0..64 * 48 * 3)
                .map(|i| (i as u8).wrapping_mul(k))
                .collect();
            enc.push(&Frame {
                width: 64,
                height: 48,
                rgb,
                depth: None,
            })?;
        }
        let bytes = enc.finish()?;
        let len = bytes.len() as u64;
        let mp4 = mp4::Mp4Reader::read_header(Cursor::new(bytes), len)?;
        let track = mp4.tracks().values().next().ok_or("no track")?;
        assert_eq!(track.sample_count(), 25);
        assert_eq!((track.width(), track.height()), (64, 48));
        assert_eq!(track.duration().as_millis(), 2500);
        Ok(())
    }

    #[test]
    fn a_video_of_no_frames_is_an_error() -> Result<(), SimError> {
        let enc = Mp4Encoder::new(VideoFormat {
            width: 64,
            height: 64,
            fps: 30,
        })?;
        assert!(matches!(enc.finish(), Err(SimError::Video(_))));
        Ok(())
    }
}
