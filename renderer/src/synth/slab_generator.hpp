#pragma once
// Voxels of the synthetic scene: a SlabReader that evaluates one field's step slab by slab.
#include "apbr/renderer/volume_input.hpp"
#include "synth/scene_model.hpp"

#include <memory>

namespace apbr::renderer::synth {

/// A reader over one kind of object at one step. `threads` >= 1 split each slab's rows. The
/// reader shares the model, so it stays valid after the scene that made it is gone.
std::unique_ptr<SlabReader> makeSceneSlabReader(std::shared_ptr<const SceneModel> model, ObjectKind kind,
                                                std::int64_t step, int threads);

} // namespace apbr::renderer::synth
