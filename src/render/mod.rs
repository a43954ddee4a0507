//! CPU differentiable rasterizer: z-buffer visibility, perspective-correct barycentrics,
//! per-vertex or UV-texture albedo, Lambertian shading under 9-coefficient spherical-harmonics
//! lighting, and analytic edge antialiasing so the image is a continuous function of the vertices.
//! Derivatives: forward mode (sparse tangent images, `forward`) and reverse mode
//! (vector-Jacobian products, `reverse`) for vertex tangents, lighting and albedo.
//! Conventions: docs/conventions.md, section "Rendering".

// Colour channels and triangle corners are fixed 3-loops that index several arrays in lockstep.
#![allow(clippy::needless_range_loop)]

mod antialias;
mod crop;
mod forward;
mod geometry;
pub mod primitives;
mod raster;
mod reverse;
mod seams;
mod sh;
mod shading;
mod sparse;
mod texture;

use facesolve_calib::PinholeCamera;

pub use crop::crop_camera;
pub use forward::TangentImages;
pub use geometry::MeshTopology;
pub use reverse::Gradient;
pub use sh::{SH_COUNT, ShLighting, sh_basis, sh_transfer};
pub use sparse::{Span, SparseImage};
pub use texture::Texture;

use crate::mesh::{TriangleMesh, VertexTangents};

#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error("mesh: {0}")]
    Mesh(String),
    #[error("albedo: {0}")]
    Albedo(String),
    #[error("background image is {got_w}x{got_h} but the camera is {w}x{h}")]
    BackgroundSize {
        got_w: u32,
        got_h: u32,
        w: u32,
        h: u32,
    },
    #[error("vertex tangents: {0}")]
    Tangents(String),
    #[error("adjoint image has {got} pixels, the render has {expected}")]
    AdjointSize { got: usize, expected: usize },
    #[error("camera: {0}")]
    Camera(String),
    #[error("crop window: {0}")]
    Crop(String),
}

/// A linear-RGB image, row-major, top row first; pixel `(x, y)` is centred at integer
/// coordinates (docs/conventions.md, "Pixels").
#[derive(Clone, Debug, PartialEq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    pub pixels: Vec<[f64; 3]>,
}

impl RgbImage {
    /// A linear-light RGB plate (`channels == 3`, checked by the caller) as a render image,
    /// e.g. the background a render is composited over.
    pub fn from_linear(plate: &facesolve_cameras::LinearImage) -> Self {
        Self {
            width: plate.width,
            height: plate.height,
            pixels: plate
                .data
                .chunks_exact(3)
                .map(|c| [c[0] as f64, c[1] as f64, c[2] as f64])
                .collect(),
        }
    }

    pub fn filled(width: u32, height: u32, colour: [f64; 3]) -> Self {
        Self {
            width,
            height,
            pixels: vec![colour; width as usize * height as usize],
        }
    }

    pub fn get(&self, x: u32, y: u32) -> [f64; 3] {
        self.pixels[y as usize * self.width as usize + x as usize]
    }
}

/// Surface reflectance, linear RGB.
#[derive(Clone, Debug)]
pub enum Albedo {
    /// One colour per mesh vertex, interpolated with perspective-correct barycentrics.
    PerVertex(Vec<[f64; 3]>),
    /// A texture sampled bilinearly at the mesh's per-vertex UVs.
    Texture(Texture),
}

impl Albedo {
    /// Number of albedo entries (vertices or texels); each has 3 channels.
    pub fn len(&self) -> usize {
        match self {
            Albedo::PerVertex(c) => c.len(),
            Albedo::Texture(t) => t.texels.len(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[derive(Clone, Debug)]
pub enum Background {
    Colour([f64; 3]),
    /// Must match the camera's size.
    Image(RgbImage),
}

/// What is rendered. Lighting is expressed in the reference frame, so one lighting serves all
/// cameras of a shoot.
#[derive(Clone, Copy)]
pub struct Scene<'a> {
    pub mesh: &'a TriangleMesh,
    pub topology: &'a MeshTopology,
    pub albedo: &'a Albedo,
    pub lighting: &'a ShLighting,
    pub background: &'a Background,
}

impl Scene<'_> {
    /// Checks counts and indices; called by every render entry point.
    pub fn validate(&self, camera: &PinholeCamera) -> Result<(), RenderError> {
        let nv = self.mesh.positions.len();
        if self.topology.triangle_count() != self.mesh.triangles.len() {
            return Err(RenderError::Mesh(format!(
                "topology was built for {} triangles, the mesh has {}",
                self.topology.triangle_count(),
                self.mesh.triangles.len()
            )));
        }
        if let Some((f, t)) = self
            .mesh
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&i| i as usize >= nv))
        {
            return Err(RenderError::Mesh(format!(
                "triangle {f} {t:?} indexes past the {nv} vertices"
            )));
        }
        if let Some(i) = self
            .mesh
            .positions
            .iter()
            .position(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(RenderError::Mesh(format!("vertex {i} is not finite")));
        }
        match self.albedo {
            Albedo::PerVertex(c) if c.len() != nv => {
                return Err(RenderError::Albedo(format!(
                    "{} vertex colours for {nv} vertices",
                    c.len()
                )));
            }
            Albedo::Texture(_) => match &self.mesh.uvs {
                None => {
                    return Err(RenderError::Albedo(
                        "a texture needs per-vertex UVs and the mesh has none".into(),
                    ));
                }
                Some(uv) if uv.len() != nv => {
                    return Err(RenderError::Albedo(format!(
                        "{} UVs for {nv} vertices",
                        uv.len()
                    )));
                }
                _ => {}
            },
            _ => {}
        }
        if let Background::Image(img) = self.background
            && (img.width != camera.width || img.height != camera.height)
        {
            return Err(RenderError::BackgroundSize {
                got_w: img.width,
                got_h: img.height,
                w: camera.width,
                h: camera.height,
            });
        }
        if camera.width == 0 || camera.height == 0 || !(camera.fx > 0.0 && camera.fy > 0.0) {
            return Err(RenderError::Camera(format!(
                "needs a positive size and focal lengths, got {}x{}, fx {} fy {}",
                camera.width, camera.height, camera.fx, camera.fy
            )));
        }
        Ok(())
    }
}

#[derive(Clone, Copy, Debug)]
pub struct RenderOptions {
    /// Analytic silhouette antialiasing (required for continuous derivatives at edges).
    pub antialias: bool,
    /// Skip triangles that wind clockwise in the image (seen from behind).
    pub cull_back_faces: bool,
    /// Triangles with a vertex closer than this (metres, camera z) are not drawn.
    pub near: f64,
    /// Blend neighbouring triangles' shadings across interior edges, so the colour has no kink
    /// where a pixel centre crosses an edge (docs/conventions.md, "Rendering").
    pub smooth_seams: bool,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            antialias: true,
            cull_back_faces: true,
            near: 1e-3,
            smooth_seams: true,
        }
    }
}

/// An albedo entry as a parameter: a vertex colour (per-vertex albedo) or a texel
/// (`row * width + column`), and a channel 0..3.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct AlbedoParam {
    pub index: usize,
    pub channel: usize,
}

#[derive(Clone, Debug, Default)]
pub enum AlbedoSelection {
    #[default]
    None,
    All,
    Some(Vec<AlbedoParam>),
}

/// The parameters to differentiate with respect to, in this order: the vertex-tangent
/// parameters (rig parameters), then the 27 lighting coefficients (`sh{j}.{r,g,b}`, j major),
/// then the selected albedo entries.
#[derive(Clone, Copy, Debug, Default)]
pub struct ParameterSet<'a> {
    pub vertex: Option<&'a VertexTangents>,
    pub lighting: bool,
    pub albedo: Option<&'a AlbedoSelection>,
}

impl ParameterSet<'_> {
    pub(crate) fn albedo_params(&self, albedo: &Albedo) -> Vec<AlbedoParam> {
        match self.albedo {
            None | Some(AlbedoSelection::None) => Vec::new(),
            Some(AlbedoSelection::Some(v)) => v.clone(),
            Some(AlbedoSelection::All) => (0..albedo.len())
                .flat_map(|index| (0..3).map(move |channel| AlbedoParam { index, channel }))
                .collect(),
        }
    }

    pub(crate) fn validate(&self, scene: &Scene) -> Result<Vec<AlbedoParam>, RenderError> {
        if let Some(t) = self.vertex {
            if t.tangents.len() != t.names.len() {
                return Err(RenderError::Tangents(format!(
                    "{} names for {} tangents",
                    t.names.len(),
                    t.tangents.len()
                )));
            }
            let nv = scene.mesh.positions.len();
            if let Some((k, v)) = t.tangents.iter().enumerate().find(|(_, v)| v.len() != nv) {
                return Err(RenderError::Tangents(format!(
                    "parameter {} has {} vertex tangents for {nv} vertices",
                    t.names[k],
                    v.len()
                )));
            }
        }
        let albedo = self.albedo_params(scene.albedo);
        if let Some(a) = albedo
            .iter()
            .find(|a| a.index >= scene.albedo.len() || a.channel >= 3)
        {
            return Err(RenderError::Albedo(format!(
                "parameter {a:?} is outside the {} albedo entries x 3 channels",
                scene.albedo.len()
            )));
        }
        Ok(albedo)
    }

    pub(crate) fn names(&self, albedo: &[AlbedoParam]) -> Vec<String> {
        let mut names: Vec<String> = self.vertex.map(|t| t.names.clone()).unwrap_or_default();
        if self.lighting {
            for j in 0..SH_COUNT {
                for c in ["r", "g", "b"] {
                    names.push(format!("sh{j}.{c}"));
                }
            }
        }
        for a in albedo {
            names.push(format!("albedo{}.{}", a.index, ["r", "g", "b"][a.channel]));
        }
        names
    }
}

/// A rendered frame: the antialiased image and what the derivative passes need.
pub struct Render {
    image: RgbImage,
    pub(crate) frame: geometry::Frame,
    background: Option<shading::BackgroundState>,
}

impl Render {
    /// A render with no buffers yet, for `Renderer::render_into`.
    pub fn empty() -> Self {
        Self {
            image: RgbImage {
                width: 0,
                height: 0,
                pixels: Vec::new(),
            },
            frame: geometry::Frame::empty(),
            background: None,
        }
    }

    /// The antialiased image.
    pub fn image(&self) -> &RgbImage {
        &self.image
    }

    pub fn into_image(self) -> RgbImage {
        self.image
    }

    /// Triangle seen through each pixel centre, `None` for background.
    pub fn triangle_at(&self, x: u32, y: u32) -> Option<u32> {
        let id = self.frame.tri_id[y as usize * self.image.width as usize + x as usize];
        (id != raster::NO_TRIANGLE).then_some(id)
    }

    /// Camera-frame depth of the surface at each pixel centre (`f64::INFINITY` on background).
    pub fn depth(&self) -> &[f64] {
        &self.frame.depth
    }

    /// Pixel positions of the mesh vertices.
    pub fn projected_vertices(&self) -> &[nalgebra::Vector2<f64>] {
        &self.frame.proj
    }
}

/// A camera plus rendering options. Cheap to build; one per camera (or crop window).
#[derive(Clone, Copy, Debug)]
pub struct Renderer {
    pub camera: PinholeCamera,
    pub options: RenderOptions,
}

impl Renderer {
    pub fn new(camera: PinholeCamera, options: RenderOptions) -> Self {
        Self { camera, options }
    }

    pub fn render(&self, scene: &Scene) -> Result<Render, RenderError> {
        let mut out = Render::empty();
        self.render_into(scene, &mut out)?;
        Ok(out)
    }

    /// As `render`, reusing the buffers of a previous render (no page faults on the image and
    /// visibility buffers when rendering repeatedly, as a solver does).
    pub fn render_into(&self, scene: &Scene, out: &mut Render) -> Result<(), RenderError> {
        scene.validate(&self.camera)?;
        let frame = &mut out.frame;
        frame.prepare(&self.camera, &self.options, scene);
        raster::rasterize(frame, &self.camera, &self.options, scene.mesh);
        shading::shade_image(
            frame,
            &self.camera,
            scene,
            &mut out.image,
            &mut out.background,
        );
        if self.options.antialias {
            let (items, written) = antialias::find_edges(frame, &self.camera, scene, &out.image);
            frame.aa = items;
            antialias::apply(&frame.aa, &mut out.image);
            if let Some(r) = written {
                shading::mark_dirty(&mut out.background, r);
            }
            frame.aa_rect = written;
        }
        Ok(())
    }

    /// Forward mode: one sparse tangent image per parameter. `render` must be this renderer's
    /// render of `scene`: its geometry and lighting are taken as rendered.
    pub fn tangents(
        &self,
        scene: &Scene,
        render: &Render,
        params: &ParameterSet,
    ) -> Result<TangentImages, RenderError> {
        let mut out = TangentImages::default();
        self.tangents_into(scene, render, params, &mut out)?;
        Ok(out)
    }

    /// As `tangents`, reusing the storage of earlier tangent images.
    pub fn tangents_into(
        &self,
        scene: &Scene,
        render: &Render,
        params: &ParameterSet,
        out: &mut TangentImages,
    ) -> Result<(), RenderError> {
        scene.validate(&self.camera)?;
        let albedo = params.validate(scene)?;
        if render.frame.tri_id.len() != render.image.pixels.len()
            || render.image.width != self.camera.width
            || render.image.height != self.camera.height
        {
            return Err(RenderError::Camera(
                "the render was not made with this renderer's camera".into(),
            ));
        }
        forward::tangents_into(self, scene, render, params, &albedo, out);
        Ok(())
    }

    /// Reverse mode: `J^T adjoint` for the same parameters, plus the gradient with respect to
    /// every reference-frame vertex position. `render` must be this renderer's render of `scene`.
    pub fn vjp(
        &self,
        scene: &Scene,
        render: &Render,
        params: &ParameterSet,
        adjoint: &[[f64; 3]],
    ) -> Result<Gradient, RenderError> {
        scene.validate(&self.camera)?;
        let albedo = params.validate(scene)?;
        if adjoint.len() != render.image.pixels.len() {
            return Err(RenderError::AdjointSize {
                got: adjoint.len(),
                expected: render.image.pixels.len(),
            });
        }
        Ok(reverse::vjp(self, scene, render, params, &albedo, adjoint))
    }
}

#[cfg(test)]
mod tests;
