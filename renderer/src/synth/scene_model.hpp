#pragma once
// The synthetic scene's model: geometry, object placement at step 0, and the closed-form
// kinematics that give every object's pose at any step. Everything here is in world units
// (micrometres) and steps; the slab generator turns poses into voxels.
#include "apbr/renderer/synthetic_scene.hpp"
#include "synth/cell_shapes.hpp"

#include <glm/glm.hpp>

#include <cstdint>
#include <span>
#include <vector>

namespace apbr::renderer::synth {

enum class ObjectKind : std::uint8_t { RedCell, Platelet };

/// An object as placed: the constants its motion is a function of.
struct PlacedObject {
  double x0 = 0.0;           // position along the vessel at step 0, from the grid's x start, [0, period)
  double radius = 0.0;       // distance of the centre from the vessel axis (constant: no migration)
  double azimuth = 0.0;      // angle of the centre about the axis, from +y towards +z
  double jefferyPhase = 0.0; // Jeffery orbit phase at step 0
  double tiltSine = 0.0;     // sine of the symmetry axis' angle out of the shear plane (constant)
  double semiAxis = 0.0;     // in-plane radius: Evans-Fung R for red cells, a for platelets
  double halfThickness = 0.0; // platelets: c; red cells: half the Evans-Fung crest thickness
};

/// An object at one step: enough to evaluate its signed distance anywhere.
struct ObjectPose {
  glm::dvec3 centre{0.0};       // world, x in [gridStart, gridStart + period)
  glm::dvec3 axis{0.0, 0.0, 1.0};
  glm::dvec2 radialOffset{0.0}; // centre's (y, z) minus the axis' (y, z)
  double stretch = 1.0;         // elongation along x, volume-preserving (y, z shrink by 1/sqrt)
  double bendRate = 0.0;        // 1/um: x displacement = -bendRate (2 radialOffset.q + |q|^2)
  double boundRadius = 0.0;     // a sphere about centre outside which the distance is >= cutoff
  double shearRate = 0.0;
  double tumbleRate = 0.0;
  double deformation = 0.0;
  double axialSpeed = 0.0;
};

class SceneModel {
public:
  explicit SceneModel(const SynthOptions& options);

  const SynthOptions& options() const { return options_; }
  double spacing() const { return options_.spacing; }
  double period() const { return period_; }         // x extent of the grid's box, um
  double gridStartX() const { return gridStartX_; } // x of the box's start face, um
  double vesselRadius() const { return vesselRadius_; }
  glm::dvec2 axis() const { return axis_; }
  double maxSpeed() const { return maxSpeed_; }
  double axialSpeed(double radius) const;
  double shearRate(double radius) const;
  double lumenVolume() const;
  /// Half the occupancy's transition width, um: beyond it outside a surface the occupancy is 0.
  double cutoff() const { return cutoff_; }
  /// Occupancy transition width in voxels (smoothstep from d = -w/2 to +w/2).
  static constexpr double kTransitionVoxels = 1.25;

  const EvansFungProfile& redCellProfile() const { return profile_; }
  const ProfileDistanceTable& redCellTable() const { return table_; }
  double redCellVolume() const { return profile_.volume(); }
  std::size_t targetRedCells() const { return targetRedCells_; }

  std::span<const PlacedObject> objects(ObjectKind kind) const {
    return kind == ObjectKind::RedCell ? std::span<const PlacedObject>(redCells_)
                                       : std::span<const PlacedObject>(platelets_);
  }
  ObjectPose pose(ObjectKind kind, const PlacedObject& object, double step) const;

  /// World position of a body-frame point (body z = the symmetry axis) of a posed object, through
  /// the same rotation, stretch and bend the distance evaluation inverts.
  static glm::dvec3 bodyToWorld(const ObjectPose& pose, glm::dvec3 body);
  /// An orthonormal (b1, b2) completing the axis to a right-handed frame.
  static void completeFrame(glm::dvec3 axis, glm::dvec3& b1, glm::dvec3& b2);

private:
  void placeObjects();

  SynthOptions options_;
  double period_ = 0.0;
  double gridStartX_ = 0.0;
  double vesselRadius_ = 0.0;
  glm::dvec2 axis_{0.0};
  double maxSpeed_ = 0.0;
  double cutoff_ = 0.0;
  EvansFungProfile profile_;
  ProfileDistanceTable table_;
  std::size_t targetRedCells_ = 0;
  std::vector<PlacedObject> redCells_;
  std::vector<PlacedObject> platelets_;
};

} // namespace apbr::renderer::synth
