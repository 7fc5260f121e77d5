use crate::geometry::*;
use crate::types::RgbImage;
#[derive(Debug, Clone, Copy, PartialEq)] pub enum Backdrop { Building, Indoor, Outdoor }
#[derive(Debug, Clone, Copy, PartialEq)] pub enum Lighting { Day, IndoorMixed, Dark }
#[derive(Debug, Clone)] pub struct SceneConfig { pub width: u32, pub height: u32, pub exposure_s: f64, pub ring_diameter_m: f64 }
impl SceneConfig { pub fn for_scene(_b: Backdrop, _l: Lighting) -> Self { SceneConfig { width: 1920, height: 1080, exposure_s: 0.02, ring_diameter_m: 0.3 } } }
pub struct RobotPose { pub position: Vec3, pub roll: f64, pub pitch: f64, pub yaw: f64 }
pub struct Renderer { w: u32, h: u32 }
impl Renderer { pub fn new(c: SceneConfig, _s: u64) -> Self { Renderer { w: c.width, h: c.height } }
 pub fn render(&self, _i: u64, _a: &CameraView, _b: &CameraView, _c: &RobotPose, _d: &RobotPose) -> RgbImage { RgbImage::new(self.w, self.h) } }
