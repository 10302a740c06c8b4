//! The detection classes of an SSD run: which objects each class covers.

use std::collections::BTreeMap;

use posekit_data::DatasetError;
use posekit_data::bop::{BopDataset, Frame};
use posekit_geometry::boxes::BBox;
use posekit_nn::ConfigError;
use serde::{Deserialize, Serialize};

/// Detection classes: class `k ≥ 1` is `names[k - 1]` and covers the object
/// ids that map to it (0 is the background).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DetectionClasses {
    /// Object id → class (1-based).
    pub class_of: BTreeMap<u32, usize>,
    /// Display name of each class.
    pub names: Vec<String>,
}

impl DetectionClasses {
    /// One class per object of the dataset; with `merge_look_alikes`, the
    /// objects the dataset's catalog lists as look-alikes of another
    /// (same texture, other geometry) share that object's class, named
    /// `object/look-alike`.
    ///
    /// # Errors
    /// An unreadable catalog.
    pub fn for_dataset(ds: &BopDataset, merge_look_alikes: bool) -> Result<Self, DatasetError> {
        let catalog = ds.catalog()?.unwrap_or_default();
        let merged: BTreeMap<u32, u32> = if merge_look_alikes {
            catalog
                .look_alikes
                .iter()
                .map(|l| (l.object, l.twin))
                .collect()
        } else {
            BTreeMap::new()
        };
        let mut class_of = BTreeMap::new();
        let mut names: Vec<String> = Vec::new();
        for &id in ds.models_info().keys() {
            if merged.contains_key(&id) {
                continue;
            }
            names.push(catalog.name(id));
            class_of.insert(id, names.len());
        }
        for (&object, &twin) in &merged {
            if let Some(&k) = class_of.get(&twin) {
                class_of.insert(object, k);
                names[k - 1] = format!("{}/{}", names[k - 1], catalog.name(object));
            }
        }
        Ok(Self { class_of, names })
    }

    /// Classes including the background.
    pub fn num_classes(&self) -> usize {
        self.names.len() + 1
    }

    /// Every object maps to a class `1..=names.len()` and every class has
    /// an object.
    ///
    /// # Errors
    /// The first object or class that breaks it, as a `classes` error.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let k = self.names.len();
        if let Some((obj, class)) = self.class_of.iter().find(|(_, c)| !(1..=k).contains(*c)) {
            return Err(ConfigError::new(
                "classes",
                format!("object {obj} maps to class {class}, outside 1..={k}"),
            ));
        }
        if let Some(empty) = (1..=k).find(|c| !self.class_of.values().any(|v| v == c)) {
            return Err(ConfigError::new(
                "classes",
                format!("class {empty} ({}) has no object", self.names[empty - 1]),
            ));
        }
        Ok(())
    }

    /// Object id of each class (the lowest that maps to it), at `k − 1`.
    pub fn object_ids(&self) -> Vec<u32> {
        let mut ids = vec![u32::MAX; self.names.len()];
        for (&obj, &k) in &self.class_of {
            if let Some(id) = ids.get_mut(k.wrapping_sub(1)) {
                *id = (*id).min(obj);
            }
        }
        ids
    }

    /// The visible boxes (frame pixels) and classes of `frame`'s instances
    /// of these classes whose box covers at least `min_area` pixels².
    pub fn frame_objects(&self, frame: &Frame, min_area: f64) -> Vec<(BBox, usize)> {
        (0..frame.instances.len())
            .filter_map(|i| {
                let class = *self.class_of.get(&frame.instances[i].obj_id)?;
                let (b, _) = frame.visible_box(i)?;
                (b.area() >= min_area).then_some((b, class))
            })
            .collect()
    }
}
