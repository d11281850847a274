#pragma once
// The sample data of DESIGN.md 4: a deterministic, time-varying, blood-flow-like scene at any
// resolution up to the reference case. A straight vessel along x holds Evans-Fung biconcave red
// cells and oblate platelets that move with a Poiseuille profile (periodic in x), tumble at a
// rate set by the local shear (Jeffery orbits) and deform with it; the vessel wall is a mesh.
// Fields: "rbc" and "platelet", uint8 smooth occupancy (255 inside, 0 outside, a smoothstep over
// about 1.25 voxels at the surface), 0 outside the lumen. Lengths are in micrometres (um), times
// in steps, unless a name says otherwise. Voxels are generated on demand, slab by slab, so memory
// stays bounded by one slab whatever the grid.
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/volume_input.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <filesystem>
#include <memory>
#include <string>

namespace apbr::renderer {

namespace synth {
class SceneModel; // private (renderer/src/synth): the placed objects and their kinematics
}

/// What to generate. validateSynthOptions() states each option's valid range.
struct SynthOptions {
  Index3 dims{256, 64, 64};      // voxels, x along the vessel; each axis 8..4096
  std::int64_t steps = 8;        // 1..1000
  std::int64_t seed = 1;         // >= 0; the same seed gives the same bytes
  int threads = 0;               // generator threads per slab, 0: hardware concurrency; 0..1024
  double haematocrit = 0.2;      // red-cell volume over lumen volume, 0..0.45 (placement may fall short)
  double flowSpeed = 4.0;        // voxels per step on the vessel axis, 0..64
  double spacing = 0.5;          // um per voxel: a red cell (7.8 um) spans about 16 voxels; 0.01..100
  double plateletsPerRedCell = 0.1; // 0..1; blood has about 0.05, doubled to populate the field
  /// Membrane relaxation time in steps: the capillary number is deformability * shear rate.
  /// 0 gives rigid cells; 0..1000.
  double deformability = 4.0;
  double stepSeconds = 1e-3;     // time between steps, for DatasetInfo::timeValues; > 0
  std::int64_t brickSize = 64;   // of the store; 8..512
  std::string name = "blood-flow-sample";
};

/// Throws RequestError naming the first option outside its range.
void validateSynthOptions(const SynthOptions& options);

/// The scene's fields, as indices into SyntheticScene::datasetInfo().fields.
enum class SceneField : std::uint8_t { RedCells = 0, Platelets = 1 };

/// One object (red cell or platelet) at a step, in world coordinates: what the voxels show.
struct SceneObjectState {
  glm::dvec3 centre{0.0};       // um; x wrapped into the grid's x extent
  glm::dvec3 axis{0.0, 0.0, 1.0}; // unit symmetry axis (the disc's normal)
  double radialDistance = 0.0;  // of the centre from the vessel axis, um
  double axialSpeed = 0.0;      // um per step, along +x
  double shearRate = 0.0;       // |du/dr| at the centre, 1 / step
  double tumbleRate = 0.0;      // mean angular speed of the Jeffery orbit, rad / step
  double deformation = 0.0;     // D = Ca / (1 + Ca) in [0, 1); 0 for platelets (rigid)
};

/// A placed scene: objects are placed once, at construction (sequential random placement with
/// overlap rejection at step 0); every later question is a pure function of (object, step).
/// Copies share the placed objects; readers keep them alive, so a reader may outlive its scene.
class SyntheticScene {
public:
  explicit SyntheticScene(SynthOptions options); // validates the options
  ~SyntheticScene();
  SyntheticScene(const SyntheticScene&) = default;
  SyntheticScene& operator=(const SyntheticScene&) = default;
  SyntheticScene(SyntheticScene&&) noexcept = default;
  SyntheticScene& operator=(SyntheticScene&&) noexcept = default;

  const SynthOptions& options() const;
  /// Grid, fields "rbc" and "platelet" (uint8, range 0..255), time values, brick size, and the
  /// "vessel_wall" mesh entry.
  DatasetInfo datasetInfo() const;
  GridGeometry grid() const;

  /// Lumen radius: half the smaller of the y and z extents less one voxel, so the wall lies
  /// inside the volume's box.
  double vesselRadius() const;
  /// World y and z of the vessel axis (the grid's centre line).
  glm::dvec2 vesselAxis() const;
  /// Poiseuille profile u(r) = u_max (1 - r^2 / R^2), um per step; 0 beyond the wall.
  double axialSpeed(double radialDistance) const;
  double lumenVolume() const; // um^3

  std::size_t redCellCount() const;
  std::size_t targetRedCellCount() const; // what the haematocrit asks for
  std::size_t plateletCount() const;
  /// Placed red-cell volume over lumen volume (at rest; deformation preserves volume).
  double placedHaematocrit() const;
  double redCellVolume() const; // um^3, Evans-Fung

  /// State of one object at a step (fractional steps allowed: the motion is continuous).
  SceneObjectState redCell(std::size_t index, double step) const;
  SceneObjectState platelet(std::size_t index, double step) const;

  /// The wall: an open-ended triangulated cylinder at vesselRadius() over the volume's full x
  /// extent, triangles wound counter-clockwise seen from outside (normals point away from the axis).
  TriangleMesh vesselWall() const;

  /// Generates one field's step slab by slab, with options().threads threads per slab. Bytes do
  /// not depend on the thread count or on how the z range is cut into slabs, and any z order is
  /// allowed. Throws RequestError if step is outside [0, steps).
  std::unique_ptr<SlabReader> slabReader(SceneField field, std::int64_t step) const;

private:
  std::shared_ptr<const synth::SceneModel> model_;
};

/// What writeSyntheticScene() made.
struct SynthReport {
  std::size_t redCells = 0;
  std::size_t targetRedCells = 0;
  std::size_t platelets = 0;
  double haematocrit = 0.0;       // placed
  std::int64_t voxels = 0;        // written, all fields and steps
  double generationSeconds = 0.0; // inside SlabReader::readSlab
  double totalSeconds = 0.0;      // placement, generation, compression, I/O
};

/// Generates every field and step into a new Zarr store at `path` (through ZarrStoreWriter,
/// which streams slab by slab) with the wall mesh, and commits. Throws RequestError for bad
/// options or when `path` exists (checked first, so a long run does not end in that error).
SynthReport writeSyntheticScene(const std::filesystem::path& path, const SynthOptions& options,
                                const StoreWriteOptions& storeOptions);

} // namespace apbr::renderer
