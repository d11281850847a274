#pragma once
// Readers and writers of the parts several messages share (README sections 3, 5, 6): request
// ids, enums, cameras, time, transfer functions, render settings. The "fields" readers read
// their keys from an object that may hold others (`envelope`: type, id) read by the caller.
#include "apbr/protocol/limits.hpp"
#include "apbr/protocol/messages.hpp"
#include "strict_json.hpp"

#include <array>
#include <span>
#include <string_view>

namespace apbr::protocol::detail {

inline constexpr std::array<EnumEntry<Projection>, 2> kProjections{
    {{"perspective", Projection::Perspective}, {"orthographic", Projection::Orthographic}}};
inline constexpr std::array<EnumEntry<TransferFunctionDomain>, 2> kDomains{
    {{"data", TransferFunctionDomain::Data}, {"normalized", TransferFunctionDomain::Normalized}}};
inline constexpr std::array<EnumEntry<RenderMode>, 3> kRenderModes{
    {{"auto", RenderMode::Auto}, {"opbr", RenderMode::Opbr}, {"ipbr", RenderMode::Ipbr}}};
inline constexpr std::array<EnumEntry<RenderMethod>, 2> kRenderMethods{
    {{"opbr", RenderMethod::Opbr}, {"ipbr", RenderMethod::Ipbr}}};
inline constexpr std::array<EnumEntry<RenderBackend>, 2> kRenderBackends{
    {{"gl", RenderBackend::Gl}, {"cpu", RenderBackend::Cpu}}};
inline constexpr std::array<EnumEntry<Estimator>, 2> kEstimators{
    {{"stochastic", Estimator::Stochastic}, {"expected", Estimator::Expected}}};
inline constexpr std::array<EnumEntry<Codec>, 2> kCodecs{{{"jpeg", Codec::Jpeg}, {"png", Codec::Png}}};
inline constexpr std::array<EnumEntry<FieldType>, 4> kFieldTypes{{{"uint8", FieldType::UInt8},
                                                                   {"uint16", FieldType::UInt16},
                                                                   {"int16", FieldType::Int16},
                                                                   {"float32", FieldType::Float32}}};
inline constexpr std::array<EnumEntry<SwitchReason>, 4> kSwitchReasons{{{"fits", SwitchReason::Fits},
                                                                        {"does_not_fit", SwitchReason::DoesNotFit},
                                                                        {"forced", SwitchReason::Forced},
                                                                        {"faster", SwitchReason::Faster}}};
inline constexpr std::array<EnumEntry<ScriptStatus>, 3> kScriptStatuses{{{"completed", ScriptStatus::Completed},
                                                                          {"cancelled", ScriptStatus::Cancelled},
                                                                          {"failed", ScriptStatus::Failed}}};

inline constexpr NumberRange kCoordinateRange{-kMaxCoordinate, kMaxCoordinate};
inline constexpr NumberRange kPositiveLength{0.0, kMaxCoordinate, true, false};
inline constexpr NumberRange kUnitRange{0.0, 1.0};
inline constexpr NumberRange kNonNegative{0.0, kMaxFinite};

/// An id: an integer within +-(2^53 - 1) or a string of 1 .. maxStringLength code points.
RequestId readRequestId(const Value& value, std::int64_t maxStringLength);
/// null for an empty id.
Json writeRequestId(const RequestId& id);
/// A reply's request_id: null or an id.
RequestId readReplyId(const Value& value);

Viewport readViewport(const Value& value);
Json writeViewport(const Viewport& viewport);

/// allRequired: every key must be present (the camera inside `opened`); else eye and target.
Camera readCamera(const Object& object, std::span<const std::string_view> envelope, bool allRequired);
void writeCamera(const Camera& camera, Json& out);

/// allRequired: a Playback (inside `opened`); else at least one key.
Time readTime(const Object& object, std::span<const std::string_view> envelope, bool allRequired);
void writeTime(const Time& time, Json& out);
Time asUpdate(const Playback& state);
Playback readPlayback(const Object& object);

TransferFunction readTransferFunction(const Object& object, std::span<const std::string_view> envelope,
                                      const Limits& limits);
void writeTransferFunction(const TransferFunction& transferFunction, Json& out);

/// allRequired: a RenderSettings (inside `opened`); else at least one key.
Render readRender(const Object& object, std::span<const std::string_view> envelope, bool allRequired);
void writeRender(const Render& render, Json& out);
Render asUpdate(const RenderSettings& settings);
RenderSettings readRenderSettings(const Object& object);

} // namespace apbr::protocol::detail
