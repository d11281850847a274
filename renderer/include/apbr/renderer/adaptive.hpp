#pragma once
// The adaptive controller's decisions (DESIGN.md 2, APBR; issue 4), GL-free and clock-free: what
// I-PBR would need on the GPU (S_D) and what there is (S_GPU), when to switch between O-PBR and
// I-PBR, how many ensembles to render this frame, and which time step to show while playing.
// Every time is passed in by the caller (seconds on any monotonic clock), so tests are exact.
// Each part has its own header; this one includes them all, with the GPU names (GpuMethod)
// their older users spell.
#include "apbr/renderer/gpu_renderer.hpp" // GpuMethod
#include "apbr/renderer/particle_radius.hpp"
#include "apbr/renderer/playback_clock.hpp"
#include "apbr/renderer/progressive_refinement.hpp"
#include "apbr/renderer/residency_estimate.hpp"
#include "apbr/renderer/switch_policy.hpp"
