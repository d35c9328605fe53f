//! SemanticKITTI raw label ids the simulator writes (see `configs/semantic-kitti.toml`), and
//! how an instance id is packed into the upper 16 bits of a `.label` entry.

/// Nothing the dataset names (sky never returns; used only as a fallback).
pub const UNLABELED: u32 = 0;
/// Parked or standing car.
pub const CAR: u32 = 10;
/// Parked bicycle without a rider.
pub const BICYCLE: u32 = 11;
/// Bus (maps to other-vehicle).
pub const BUS: u32 = 13;
/// Parked motorcycle without a rider.
pub const MOTORCYCLE: u32 = 15;
/// Truck.
pub const TRUCK: u32 = 18;
/// Other vehicle: trailers, caravans, vans of odd shape.
pub const OTHER_VEHICLE: u32 = 20;
/// Standing person.
pub const PERSON: u32 = 30;
/// Bicyclist: the rider *and* the bicycle ridden (the SemanticKITTI convention).
pub const BICYCLIST: u32 = 31;
/// Motorcyclist: the rider and the motorcycle ridden.
pub const MOTORCYCLIST: u32 = 32;
/// Road surface.
pub const ROAD: u32 = 40;
/// Parking strip or lot.
pub const PARKING: u32 = 44;
/// Sidewalk, including the curb face.
pub const SIDEWALK: u32 = 48;
/// Other ground: gravel, traffic islands, paved yards.
pub const OTHER_GROUND: u32 = 49;
/// Building.
pub const BUILDING: u32 = 50;
/// Fence and wall.
pub const FENCE: u32 = 51;
/// Other structure (bus shelters, kiosks; unlabeled after the learning map).
pub const OTHER_STRUCTURE: u32 = 52;
/// Lane marking (maps to road).
pub const LANE_MARKING: u32 = 60;
/// Vegetation: tree crowns, bushes, hedges.
pub const VEGETATION: u32 = 70;
/// Tree trunk.
pub const TRUNK: u32 = 71;
/// Terrain: grass and soil.
pub const TERRAIN: u32 = 72;
/// Pole: street lamps, sign posts, utility poles.
pub const POLE: u32 = 80;
/// Traffic sign plate.
pub const TRAFFIC_SIGN: u32 = 81;
/// Other object (bins, bollards, benches; unlabeled after the learning map).
pub const OTHER_OBJECT: u32 = 99;

/// The raw id of the moving variant of a thing class, or the id itself for classes that have
/// no moving variant.
pub fn moving(raw: u32) -> u32 {
    match raw {
        CAR => 252,
        BICYCLIST => 253,
        PERSON => 254,
        MOTORCYCLIST => 255,
        BUS => 257,
        TRUCK => 258,
        OTHER_VEHICLE => 259,
        other => other,
    }
}

/// A `.label` entry: semantic id in the lower 16 bits, instance id in the upper 16.
pub fn pack(raw: u32, instance: u32) -> u32 {
    (raw & 0xFFFF) | ((instance & 0xFFFF) << 16)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn moving_ids_and_packing() {
        assert_eq!(moving(CAR), 252);
        assert_eq!(moving(ROAD), ROAD);
        assert_eq!(pack(PERSON, 7), (7 << 16) | 30);
        assert_eq!(pack(moving(MOTORCYCLIST), 0x1_0003) >> 16, 3);
    }
}
