#pragma once
// The one place protocol messages meet renderer types (DESIGN.md 3: the renderer knows no
// messages, the protocol no renderer): the server translates what clients send, and the client
// tools translate the cameras their scripts compute.
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <string>

namespace apbr::server {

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

} // namespace apbr::server
