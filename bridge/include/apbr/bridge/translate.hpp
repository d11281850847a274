#pragma once
// Protocol messages as renderer types and back (DESIGN.md 3: the renderer knows no messages, the
// protocol no renderer): the server translates what clients send, and the client tools translate
// the cameras their scripts compute.
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <cstdint>
#include <string>

namespace apbr::bridge {

/// A camera message as a renderer camera, validated (RequestError names the problem).
renderer::Camera toRenderer(const protocol::Camera& camera);
protocol::Camera toProtocol(const renderer::Camera& camera);

/// A TF message for `field` (points or a preset name) as a renderer TF over the field's value
/// range; `defaultDtRef` where the message gives none. Throws RequestError for an unknown preset
/// or invalid points.
renderer::TransferFunction toRenderer(const protocol::TransferFunction& message, const renderer::FieldInfo& field,
                                      double defaultDtRef);
/// A renderer TF as the points message for `field`, in data values.
protocol::TransferFunction toProtocol(const std::string& field, const renderer::TransferFunction& tf);

protocol::FieldType toProtocol(renderer::ScalarType type);
/// A dataset as the datasets message describes it: grid, world bounds, fields, steps, meshes, and
/// the grids of its `levels` levels of detail (renderer::levelGrid; ZarrStore::levelCount).
protocol::DatasetDescription describe(const std::string& name, const renderer::DatasetInfo& info, int levels = 1);
/// A field's histogram at `step` as the histogram message.
protocol::Histogram toProtocol(const std::string& field, std::int64_t step, const renderer::FieldHistogram& histogram);

} // namespace apbr::bridge
