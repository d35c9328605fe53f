//! Surface materials: how much light a surface returns (remission) and how a ray behaves on
//! it (solid, glass, porous mesh, volumetric foliage, facade with windows, spoked wheel).

/// How a surface treats a ray that reaches it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Surface {
    /// Returns at the surface.
    Solid,
    /// Glass: often no return at all, otherwise a weak return at the surface.
    Glass {
        /// Probability that the ray returns nothing.
        dropout: f32,
    },
    /// A mesh (chain-link fence, railing): the ray passes through with this probability.
    Porous {
        /// Probability of passing through.
        pass: f32,
    },
    /// Foliage: the return comes from inside the volume, an exponentially distributed depth
    /// past the entry; rays that would go deeper than the volume pass through.
    Foliage {
        /// Mean penetration depth, metres.
        depth: f32,
    },
    /// A building facade with a regular grid of windows: hits on a window pane return nothing
    /// or a return from the room behind.
    Facade {
        /// Storey height, metres.
        storey: f32,
        /// Window pitch along the facade, metres.
        pitch: f32,
        /// Window width as a share of the pitch.
        window: f32,
    },
    /// A wheel seen side-on: inside `rim` metres from the hub the ray meets only spokes.
    Wheel {
        /// Radius inside which the wheel is open.
        rim: f32,
    },
}

/// A surface's optical description.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Material {
    /// Mean remission in [0, 1] (KITTI scale) at normal incidence.
    pub albedo: f32,
    /// How the surface treats rays.
    pub surface: Surface,
}

impl Material {
    /// A solid surface of remission `albedo`.
    pub const fn solid(albedo: f32) -> Self {
        Self {
            albedo,
            surface: Surface::Solid,
        }
    }

    /// A surface of remission `albedo` with ray behaviour `surface`.
    pub const fn new(albedo: f32, surface: Surface) -> Self {
        Self { albedo, surface }
    }
}

/// Asphalt.
pub const ASPHALT: Material = Material::solid(0.25);
/// Painted lane marking.
pub const MARKING: Material = Material::solid(0.62);
/// Paving stones.
pub const PAVING: Material = Material::solid(0.32);
/// Grass and soil.
pub const GRASS: Material = Material::solid(0.42);
/// Gravel.
pub const GRAVEL: Material = Material::solid(0.33);
/// Leaves, volumetric.
pub const LEAVES: Material = Material::new(0.5, Surface::Foliage { depth: 0.35 });
/// Hedge, denser than a crown.
pub const HEDGE: Material = Material::new(0.48, Surface::Foliage { depth: 0.15 });
/// Bark.
pub const BARK: Material = Material::solid(0.32);
/// Painted or galvanised metal (poles).
pub const POLE_METAL: Material = Material::solid(0.35);
/// Retro-reflective sign face.
pub const SIGN_FACE: Material = Material::solid(0.92);
/// Car glass.
pub const CAR_GLASS: Material = Material::new(0.08, Surface::Glass { dropout: 0.45 });
/// Tyre rubber.
pub const TYRE: Material = Material::solid(0.06);
/// Skin.
pub const SKIN: Material = Material::solid(0.4);
/// Concrete wall.
pub const CONCRETE: Material = Material::solid(0.3);
/// Chain-link mesh.
pub const MESH: Material = Material::new(0.3, Surface::Porous { pass: 0.55 });
/// Wooden planks with gaps.
pub const PICKET: Material = Material::new(0.35, Surface::Porous { pass: 0.3 });
/// Shop window glass.
pub const SHOP_GLASS: Material = Material::new(0.1, Surface::Glass { dropout: 0.7 });

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn albedos_are_in_kitti_range() {
        for m in [
            ASPHALT, MARKING, PAVING, GRASS, LEAVES, SIGN_FACE, TYRE, MESH,
        ] {
            assert!((0.0..=1.0).contains(&m.albedo));
        }
        const { assert!(SIGN_FACE.albedo > MARKING.albedo && MARKING.albedo > ASPHALT.albedo) };
    }
}
