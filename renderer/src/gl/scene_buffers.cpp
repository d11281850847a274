#include "gl/scene_buffers.hpp"

#include <cmath>

namespace apbr::renderer::gl {

FrameUniforms makeFrameUniforms(const Camera& camera, const GridGeometry& grid, const RenderSettings& settings,
                                int layerCount, const FrameKeys& keys) {
  const glm::dvec3 forward = glm::normalize(camera.target - camera.eye);
  const glm::dvec3 right = glm::normalize(glm::cross(forward, camera.up));
  const glm::dvec3 up = glm::cross(right, forward);
  const double aspect = double(settings.width) / double(settings.height);
  glm::dmat4 flipY(1.0);
  flipY[1][1] = -1.0;
  FrameUniforms u{};
  const glm::dmat4 worldFromIndex = grid.worldFromIndex();
  u.worldFromIndex = glm::mat4(worldFromIndex);
  u.indexFromWorld = glm::mat4(glm::inverse(worldFromIndex));
  u.clipFromWorld = glm::mat4(flipY * camera.projectionMatrix(aspect) * camera.viewMatrix());
  const bool ortho = camera.projection == Projection::Orthographic;
  u.eye = glm::vec4(glm::vec3(camera.eye), ortho ? 1.0f : 0.0f);
  u.forward = glm::vec4(glm::vec3(forward), float(camera.nearPlane));
  u.right = glm::vec4(glm::vec3(right), float(ortho ? 0.5 * camera.orthoHeight : std::tan(glm::radians(camera.fovYDegrees) * 0.5)));
  u.up = glm::vec4(glm::vec3(up), float(aspect));
  const glm::dvec3 boxEnd = grid.indexBoxMax() + 0.5; // dims, or where a coarse level's box ends
  u.gridDims = glm::vec4(glm::vec3(boxEnd), float(settings.stepFraction * grid.smallestWorldSpacing()));
  u.shading = glm::vec4(float(settings.shading.ambient), float(settings.shading.diffuse), float(settings.shading.specular),
                        float(settings.shading.shininess));
  u.background = glm::vec4(settings.background);
  u.image = glm::ivec4(settings.width, settings.height, keys.ensembleBase, layerCount);
  u.keys = glm::uvec4(keys.seed, keys.frame, keys.step, settings.shading.enabled ? 1u : 0u);
  u.limits = glm::vec4(float(camera.farPlane), float(settings.terminationTransmittance), 0.0f, 0.0f);
  return u;
}

FrameUniformBuffer::FrameUniformBuffer(GpuMemoryAccount& account)
    : buffer_(account, GpuMemoryUse::Scratch, sizeof(FrameUniforms), nullptr, GL_DYNAMIC_STORAGE_BIT) {}

void FrameUniformBuffer::update(const FrameUniforms& uniforms) {
  glNamedBufferSubData(buffer_.get(), 0, sizeof(FrameUniforms), &uniforms);
}

void FrameUniformBuffer::bind() const { glBindBufferBase(GL_UNIFORM_BUFFER, kFrameUniforms, buffer_.get()); }

TransferFunctionBuffers::TransferFunctionBuffers(GpuMemoryAccount& account, const std::vector<FieldLayer>& layerList) {
  std::vector<LayerGpu> layers;
  std::vector<glm::vec4> colours;
  std::vector<glm::vec2> opacities;
  for (const auto& layer : layerList) {
    LayerGpu g{};
    g.colourBegin = static_cast<std::uint32_t>(colours.size());
    g.opacityBegin = static_cast<std::uint32_t>(opacities.size());
    for (const auto& p : layer.tf.colourPoints()) colours.emplace_back(float(p.value), glm::vec3(p.colour));
    for (const auto& p : layer.tf.opacityPoints()) opacities.emplace_back(float(p.value), float(p.alpha));
    g.colourCount = static_cast<std::uint32_t>(layer.tf.colourPoints().size());
    g.opacityCount = static_cast<std::uint32_t>(layer.tf.opacityPoints().size());
    g.dtRef = float(layer.tf.dtRef());
    g.field = static_cast<std::uint32_t>(layer.field);
    g.maxAlpha = float(TransferFunction::kMaxAlpha);
    layers.push_back(g);
  }
  auto bytes = [](const auto& v) { return static_cast<std::int64_t>(v.size() * sizeof(v[0])); };
  layers_ = Buffer(account, GpuMemoryUse::Scratch, bytes(layers), layers.empty() ? nullptr : layers.data(), 0);
  colours_ = Buffer(account, GpuMemoryUse::Scratch, bytes(colours), colours.empty() ? nullptr : colours.data(), 0);
  opacities_ = Buffer(account, GpuMemoryUse::Scratch, bytes(opacities), opacities.empty() ? nullptr : opacities.data(), 0);
}

void TransferFunctionBuffers::bind() const {
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kLayers, layers_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kColourPoints, colours_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kOpacityPoints, opacities_.get());
}

} // namespace apbr::renderer::gl
