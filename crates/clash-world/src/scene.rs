//! The scene file: a single-floor house as rooms, walls, doorways and furnished objects.
//!
//! Scenes are plain JSON (see `docs/scene-format.md`), so users can author or edit them. All
//! geometry is axis-aligned boxes in the Habitat frame (y up, metres).

use serde::{Deserialize, Serialize};
use std::fmt;

/// Version written into every scene file; a reader refuses other versions.
pub const SCENE_FORMAT_VERSION: u32 = 1;

/// An axis-aligned box, `min` and `max` corners `[x, y, z]`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Box3 {
    pub min: [f64; 3],
    pub max: [f64; 3],
}

impl Box3 {
    pub fn new(min: [f64; 3], max: [f64; 3]) -> Self {
        Self { min, max }
    }
    /// Footprint on the floor (x, z).
    pub fn footprint(&self) -> Rect {
        Rect {
            min: [self.min[0], self.min[2]],
            max: [self.max[0], self.max[2]],
        }
    }
    pub fn is_valid(&self) -> bool {
        (0..3).all(|i| {
            self.min[i].is_finite() && self.max[i].is_finite() && self.min[i] <= self.max[i]
        })
    }
}

/// An axis-aligned rectangle on the floor plane, `[x, z]` corners.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rect {
    pub min: [f64; 2],
    pub max: [f64; 2],
}

impl Rect {
    pub fn new(min: [f64; 2], max: [f64; 2]) -> Self {
        Self { min, max }
    }
    pub fn width(&self) -> f64 {
        self.max[0] - self.min[0]
    }
    pub fn depth(&self) -> f64 {
        self.max[1] - self.min[1]
    }
    pub fn area(&self) -> f64 {
        self.width() * self.depth()
    }
    pub fn center(&self) -> [f64; 2] {
        [
            (self.min[0] + self.max[0]) / 2.0,
            (self.min[1] + self.max[1]) / 2.0,
        ]
    }
    pub fn contains(&self, p: [f64; 2]) -> bool {
        p[0] >= self.min[0] && p[0] <= self.max[0] && p[1] >= self.min[1] && p[1] <= self.max[1]
    }
    pub fn shrink(&self, by: f64) -> Rect {
        Rect {
            min: [self.min[0] + by, self.min[1] + by],
            max: [self.max[0] - by, self.max[1] - by],
        }
    }
    pub fn expand(&self, by: f64) -> Rect {
        self.shrink(-by)
    }
    /// Whether the interiors overlap (touching edges do not count).
    pub fn overlaps(&self, o: &Rect) -> bool {
        self.min[0] < o.max[0]
            && o.min[0] < self.max[0]
            && self.min[1] < o.max[1]
            && o.min[1] < self.max[1]
    }
    /// Euclidean distance from `p` to the rectangle (0 inside).
    pub fn distance(&self, p: [f64; 2]) -> f64 {
        let dx = (self.min[0] - p[0]).max(p[0] - self.max[0]).max(0.0);
        let dz = (self.min[1] - p[1]).max(p[1] - self.max[1]).max(0.0);
        dx.hypot(dz)
    }
    /// Signed distance: negative inside (minus the distance to the nearest edge).
    pub fn signed_distance(&self, p: [f64; 2]) -> f64 {
        let dx = (self.min[0] - p[0]).max(p[0] - self.max[0]);
        let dz = (self.min[1] - p[1]).max(p[1] - self.max[1]);
        if dx <= 0.0 && dz <= 0.0 {
            dx.max(dz)
        } else {
            dx.max(0.0).hypot(dz.max(0.0))
        }
    }
}

macro_rules! named_enum {
    ($(#[$m:meta])* $name:ident { $($variant:ident => $text:literal),+ $(,)? }) => {
        $(#[$m])*
        #[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
        #[serde(rename_all = "snake_case")]
        pub enum $name { $($variant),+ }
        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            /// The words an instruction uses for it.
            pub fn words(self) -> &'static str {
                match self { $($name::$variant => $text),+ }
            }
        }
        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result { f.write_str(self.words()) }
        }
    };
}

named_enum!(
    /// The room types of the built-in world.
    RoomType {
        Bedroom => "bedroom",
        Bathroom => "bathroom",
        Kitchen => "kitchen",
        LivingRoom => "living room",
        DiningRoom => "dining room",
        Office => "office",
        Hallway => "hallway",
        Laundry => "laundry room",
    }
);

named_enum!(
    /// Object categories the world furnishes rooms with.
    Category {
        Bed => "bed",
        Nightstand => "nightstand",
        Wardrobe => "wardrobe",
        Dresser => "dresser",
        Sofa => "sofa",
        Armchair => "armchair",
        CoffeeTable => "coffee table",
        Tv => "tv",
        Shelf => "shelf",
        Plant => "plant",
        Lamp => "lamp",
        Rug => "rug",
        Painting => "painting",
        Piano => "piano",
        Table => "table",
        Chair => "chair",
        Desk => "desk",
        Fridge => "fridge",
        Oven => "oven",
        Cabinet => "cabinet",
        Sink => "sink",
        Toilet => "toilet",
        Bathtub => "bathtub",
        WashingMachine => "washing machine",
        Mirror => "mirror",
    }
);

named_enum!(
    /// The named colours objects come in.
    NamedColor {
        Red => "red",
        Orange => "orange",
        Yellow => "yellow",
        Green => "green",
        Blue => "blue",
        Purple => "purple",
        Pink => "pink",
        Brown => "brown",
        Black => "black",
        White => "white",
        Gray => "gray",
    }
);

impl NamedColor {
    pub fn rgb(self) -> [u8; 3] {
        match self {
            NamedColor::Red => [200, 40, 40],
            NamedColor::Orange => [235, 130, 30],
            NamedColor::Yellow => [230, 210, 50],
            NamedColor::Green => [50, 150, 60],
            NamedColor::Blue => [45, 80, 200],
            NamedColor::Purple => [120, 50, 160],
            NamedColor::Pink => [235, 140, 180],
            NamedColor::Brown => [115, 75, 40],
            NamedColor::Black => [30, 30, 30],
            NamedColor::White => [240, 240, 235],
            NamedColor::Gray => [128, 128, 128],
        }
    }
}

/// Floor patterns; together with the colours they make room types look different.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FloorPattern {
    /// Planks along x, 0.15 m wide.
    Planks,
    /// Checkerboard of 0.3 m tiles in the floor colour and a second colour.
    Checker,
    /// Plain carpet with fine noise.
    Carpet,
    /// 0.6 m stone tiles with grout lines.
    Tiles,
}

/// Wall patterns.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WallPattern {
    Plain,
    /// 0.2 m tiles with grout lines (bathrooms, kitchens).
    Tiled,
    /// Vertical stripes 0.25 m wide.
    Striped,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Room {
    pub id: usize,
    #[serde(rename = "type")]
    pub room_type: RoomType,
    /// The room's floor area, wall centre lines included.
    pub rect: Rect,
    pub floor_rgb: [u8; 3],
    pub floor_rgb2: [u8; 3],
    pub floor_pattern: FloorPattern,
    pub wall_rgb: [u8; 3],
    pub wall_pattern: WallPattern,
}

/// A gap in a wall between two rooms.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Doorway {
    pub rooms: [usize; 2],
    /// Centre of the gap on the floor, `[x, z]`.
    pub center: [f64; 2],
    pub width_m: f64,
    /// `x` when the wall runs along x (the gap spans x), `z` otherwise.
    pub axis: char,
    /// `door` (a door-sized gap) or `passage` (a wide opening).
    pub kind: String,
}

/// One piece of furniture: one or more boxes, one category, one named colour.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Object {
    pub id: usize,
    pub category: Category,
    pub color: NamedColor,
    pub room: usize,
    pub parts: Vec<Part>,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    #[serde(flatten)]
    pub bounds: Box3,
    pub rgb: [u8; 3],
}

impl Object {
    /// Footprint of the whole object.
    pub fn footprint(&self) -> Rect {
        let mut r = Rect::new([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for p in &self.parts {
            let f = p.bounds.footprint();
            r.min = [r.min[0].min(f.min[0]), r.min[1].min(f.min[1])];
            r.max = [r.max[0].max(f.max[0]), r.max[1].max(f.max[1])];
        }
        r
    }
    pub fn center(&self) -> [f64; 2] {
        self.footprint().center()
    }
    /// "the red sofa"
    pub fn describe(&self) -> String {
        format!("{} {}", self.color, self.category)
    }
}

/// A house.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scene {
    pub format_version: u32,
    pub name: String,
    /// The seed that generated it (0 for hand-made scenes).
    pub seed: u64,
    pub ceiling_height_m: f64,
    /// Outer footprint (wall centre lines).
    pub footprint: Rect,
    pub rooms: Vec<Room>,
    pub walls: Vec<Box3>,
    pub doorways: Vec<Doorway>,
    pub objects: Vec<Object>,
}

impl Scene {
    /// A single walled room with its floor over x ∈ [0, width], z ∈ [0, depth] (walls 0.1 m
    /// thick outside it, ceiling 2.5 m) and 1 m tall red cabinets on the given floor
    /// rectangles: a hand-built scene for tests, examples and controller tuning.
    pub fn box_room(name: &str, width_m: f64, depth_m: f64, obstacles: &[Rect]) -> Scene {
        let h = 2.5;
        let (w, d) = (width_m, depth_m);
        let walls = vec![
            Box3::new([-0.1, 0.0, -0.1], [w + 0.1, h, 0.0]),
            Box3::new([-0.1, 0.0, d], [w + 0.1, h, d + 0.1]),
            Box3::new([-0.1, 0.0, -0.1], [0.0, h, d + 0.1]),
            Box3::new([w, 0.0, -0.1], [w + 0.1, h, d + 0.1]),
        ];
        let objects = obstacles
            .iter()
            .enumerate()
            .map(|(id, r)| Object {
                id,
                category: Category::Cabinet,
                color: NamedColor::Red,
                room: 0,
                parts: vec![Part {
                    bounds: Box3::new([r.min[0], 0.0, r.min[1]], [r.max[0], 1.0, r.max[1]]),
                    rgb: NamedColor::Red.rgb(),
                }],
            })
            .collect();
        Scene {
            format_version: SCENE_FORMAT_VERSION,
            name: name.into(),
            seed: 0,
            ceiling_height_m: h,
            footprint: Rect::new([-0.1, -0.1], [w + 0.1, d + 0.1]),
            rooms: vec![Room {
                id: 0,
                room_type: RoomType::LivingRoom,
                rect: Rect::new([-0.05, -0.05], [w + 0.05, d + 0.05]),
                floor_rgb: [150, 100, 60],
                floor_rgb2: [140, 90, 50],
                floor_pattern: FloorPattern::Planks,
                wall_rgb: [220, 200, 170],
                wall_pattern: WallPattern::Plain,
            }],
            walls,
            doorways: vec![],
            objects,
        }
    }

    /// The room whose rectangle contains `p` (x, z), if any.
    pub fn room_at(&self, p: [f64; 2]) -> Option<&Room> {
        self.rooms.iter().find(|r| r.rect.contains(p))
    }

    /// Check the invariants a scene file must satisfy; the error names the offending item.
    pub fn validate(&self) -> Result<(), InvalidScene> {
        self.check_invariants().map_err(InvalidScene)
    }

    fn check_invariants(&self) -> Result<(), String> {
        if self.format_version != SCENE_FORMAT_VERSION {
            return Err(format!(
                "format_version is {}, this build reads {}",
                self.format_version, SCENE_FORMAT_VERSION
            ));
        }
        if !(self.ceiling_height_m.is_finite() && self.ceiling_height_m > 0.5) {
            return Err(format!(
                "ceiling_height_m {} is not a height",
                self.ceiling_height_m
            ));
        }
        if self.rooms.is_empty() {
            return Err("rooms is empty".into());
        }
        for (i, r) in self.rooms.iter().enumerate() {
            if r.id != i {
                return Err(format!("rooms[{i}].id is {}, expected {i}", r.id));
            }
            if !(r.rect.width() > 0.0 && r.rect.depth() > 0.0) {
                return Err(format!("rooms[{i}].rect is empty or not finite"));
            }
        }
        for (i, w) in self.walls.iter().enumerate() {
            if !w.is_valid() {
                return Err(format!("walls[{i}] has min > max or a non-finite corner"));
            }
        }
        for (i, d) in self.doorways.iter().enumerate() {
            if d.rooms.iter().any(|&r| r >= self.rooms.len()) {
                return Err(format!(
                    "doorways[{i}].rooms names a room that does not exist"
                ));
            }
        }
        for (i, o) in self.objects.iter().enumerate() {
            if o.room >= self.rooms.len() {
                return Err(format!("objects[{i}].room {} does not exist", o.room));
            }
            if o.parts.is_empty() {
                return Err(format!("objects[{i}] has no parts"));
            }
            if let Some(j) = o.parts.iter().position(|p| !p.bounds.is_valid()) {
                return Err(format!(
                    "objects[{i}].parts[{j}] has min > max or a non-finite corner"
                ));
            }
        }
        Ok(())
    }
}

/// A scene that breaks an invariant; the message names the offending item.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct InvalidScene(pub String);
