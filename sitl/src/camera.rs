//! The vehicle's camera: a pinhole camera pitched down (forward-looking unless `yaw_deg` turns it), rendered per
//! pixel by ray casting into the [`World`], with underwater effects — per-channel attenuation over the light's two-way path, vehicle lights with
//! cosine and inverse-square falloff, a little downwelling daylight, backscatter that veils distant surfaces, and
//! sensor noise.

use image::{Rgb, RgbImage};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::world::World;

/// The camera (`[camera]` in a scenario).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSpec {
    /// Render frames at all.
    pub enabled: bool,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Horizontal field of view, degrees.
    pub hfov_deg: f64,
    /// Frames per second.
    pub rate_hz: f64,
    /// Mounting pitch below the vehicle's forward axis, degrees.
    pub pitch_down_deg: f64,
    /// Mounting yaw to starboard of the vehicle's forward axis, degrees (90: looking out to the right).
    pub yaw_deg: f64,
    /// JPEG quality, 1–100.
    pub jpeg_quality: u8,
}

impl Default for CameraSpec {
    fn default() -> Self {
        Self {
            enabled: true,
            width: 640,
            height: 480,
            hfov_deg: 80.0,
            rate_hz: 5.0,
            pitch_down_deg: 35.0,
            yaw_deg: 0.0,
            jpeg_quality: 90,
        }
    }
}

/// The water and the lights (`[water]` in a scenario).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WaterSpec {
    /// Attenuation coefficients per metre [red, green, blue].
    pub attenuation_per_m: [f64; 3],
    /// Backscatter coefficient per metre (turbidity).
    pub turbidity_per_m: f64,
    /// Colour of the veiling light [red, green, blue], linear, in [0, 1].
    pub backscatter_colour: [f64; 3],
    /// Power of the vehicle's lights (irradiance at 1 m), linear units.
    pub light_power: f64,
    /// Downwelling daylight at the surface, linear units.
    pub daylight: f64,
    /// σ of the sensor noise, 8-bit levels.
    pub noise_levels: f64,
}

impl Default for WaterSpec {
    fn default() -> Self {
        Self {
            attenuation_per_m: [0.18, 0.07, 0.10],
            turbidity_per_m: 0.12,
            backscatter_colour: [0.01, 0.07, 0.09],
            light_power: 14.0,
            daylight: 0.15,
            noise_levels: 2.0,
        }
    }
}

/// A camera ready to render.
pub struct Camera {
    spec: CameraSpec,
    water: WaterSpec,
    /// Camera frame (x right, y down, z forward) to body frame (FRD).
    body_from_camera: Matrix3<f64>,
    focal_px: f64,
    noise_seed: u64,
}

impl Camera {
    /// A camera with its mounting, water and noise seed.
    pub fn new(spec: &CameraSpec, water: &WaterSpec, noise_seed: u64) -> Self {
        let level = Matrix3::new(0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0);
        let pitch =
            UnitQuaternion::from_euler_angles(0.0, -spec.pitch_down_deg.to_radians(), spec.yaw_deg.to_radians());
        Self {
            spec: spec.clone(),
            water: water.clone(),
            body_from_camera: pitch.to_rotation_matrix().into_inner() * level,
            focal_px: spec.width as f64 / 2.0 / (spec.hfov_deg.to_radians() / 2.0).tan(),
            noise_seed,
        }
    }

    /// Focal length, pixels.
    pub fn focal_px(&self) -> f64 {
        self.focal_px
    }

    /// Renders the view from a vehicle at `position_ned` with attitude `ned_from_body`; `frame` seeds the noise.
    pub fn render(
        &self,
        world: &World,
        position_ned: Vector3<f64>,
        ned_from_body: &UnitQuaternion<f64>,
        frame: u64,
    ) -> RgbImage {
        let (w, h) = (self.spec.width, self.spec.height);
        let mut img = RgbImage::new(w, h);
        let ned_from_camera = ned_from_body.to_rotation_matrix().into_inner() * self.body_from_camera;
        let threads = std::thread::available_parallelism().map_or(1, |n| n.get()).clamp(1, 8);
        let rows_per = (h as usize).div_ceil(threads);
        let row_bytes = w as usize * 3;
        std::thread::scope(|scope| {
            for (chunk, buf) in img.chunks_mut(rows_per * row_bytes).enumerate() {
                let ned_from_camera = &ned_from_camera;
                scope.spawn(move || {
                    for (r, row) in buf.chunks_mut(row_bytes).enumerate() {
                        let v = (chunk * rows_per + r) as u32;
                        for u in 0..w {
                            let px = self.shade(world, position_ned, ned_from_camera, u, v, frame);
                            row[u as usize * 3..u as usize * 3 + 3].copy_from_slice(&px.0);
                        }
                    }
                });
            }
        });
        img
    }

    fn shade(
        &self,
        world: &World,
        origin: Vector3<f64>,
        ned_from_camera: &Matrix3<f64>,
        u: u32,
        v: u32,
        frame: u64,
    ) -> Rgb<u8> {
        let (cx, cy) = (self.spec.width as f64 / 2.0, self.spec.height as f64 / 2.0);
        let ray_camera =
            Vector3::new((u as f64 + 0.5 - cx) / self.focal_px, (v as f64 + 0.5 - cy) / self.focal_px, 1.0);
        let dir = (ned_from_camera * ray_camera).normalize();
        let wt = &self.water;
        let max_range = 30.0;
        let mut colour = [0.0; 3];
        let hit = world.trace(origin, dir, max_range);
        let range = hit.map_or(max_range, |h| h.range_m);
        if let Some(hit) = hit {
            let cos_light = hit.normal.dot(&(-dir)).max(0.0);
            let lamp = wt.light_power * cos_light / (range * range).max(0.25);
            let point = origin + dir * range;
            let sky = wt.daylight * (-hit.normal.z).max(0.0);
            for ((out, &c), &albedo) in colour.iter_mut().zip(&wt.attenuation_per_m).zip(&hit.albedo) {
                let lit = lamp * (-2.0 * c * range).exp() + sky * (-c * (point.z.max(0.0) + range)).exp();
                *out = albedo * lit;
            }
        }
        // Backscatter veils with range; beyond the lights it is the water's colour.
        let veil = 1.0 - (-wt.turbidity_per_m * range).exp();
        let daylight_here = (-0.08 * origin.z.max(0.0)).exp();
        for (out, &b) in colour.iter_mut().zip(&wt.backscatter_colour) {
            *out += b * veil * (0.5 + 0.5 * daylight_here);
        }
        let noise_at = |k: u64| {
            let n =
                unit_hash(self.noise_seed ^ frame.wrapping_mul(0x2545_F491_4F6C_DD1D), (v as u64) << 32 | u as u64, k);
            (n - 0.5) * 12f64.sqrt() * wt.noise_levels
        };
        let to_u8 = |c: f64, k: u64| {
            let g = c.max(0.0).powf(1.0 / 2.2).min(1.0) * 255.0 + noise_at(k);
            g.round().clamp(0.0, 255.0) as u8
        };
        Rgb([to_u8(colour[0], 0), to_u8(colour[1], 1), to_u8(colour[2], 2)])
    }
}

fn unit_hash(seed: u64, a: u64, b: u64) -> f64 {
    let mut h = seed ^ 0xD6E8_FEB8_6659_FD93;
    for v in [a, b] {
        h ^= v.wrapping_mul(0xBF58_476D_1CE4_E5B9);
        h = (h ^ (h >> 31)).wrapping_mul(0x94D0_49BB_1331_11EB);
        h ^= h >> 29;
    }
    (h >> 11) as f64 / (1u64 << 53) as f64
}
