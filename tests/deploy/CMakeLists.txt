# The deployment files (deploy/Dockerfile, deploy/k8s), checked without Docker or a cluster:
# a Dockerfile linter, the Kubernetes API schema with the deployment's own rules, and the image's
# runtime packages against the libraries of the binaries built here.
set(APBR_TEST_TOOLS_DIR "/opt/apbr/test-tools" CACHE PATH "npm tools for the tests (deploy/install-deps.sh)")
set(deploy_dir ${CMAKE_SOURCE_DIR}/deploy)

add_test(NAME deploy.dockerfile_lint
         COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/lint_dockerfile.py
                 ${APBR_TEST_TOOLS_DIR}/node_modules/.bin/dockerfile-utils ${deploy_dir}/Dockerfile)
add_test(NAME deploy.dockerignore
         COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/check_dockerignore.py ${CMAKE_SOURCE_DIR})
add_test(NAME deploy.k8s_manifests
         COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/validate_k8s.py ${deploy_dir}/k8s
                 ${CMAKE_SOURCE_DIR}/config/server.json)
add_test(NAME deploy.k8s_validator_catches_breakage
         COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/validate_k8s_test.py ${deploy_dir}/k8s
                 ${CMAKE_SOURCE_DIR}/config/server.json)

# The image is built from a plain release build: sanitizer and fuzzing builds link runtimes the
# image never carries.
if(NOT APBR_SANITIZE AND NOT APBR_FUZZ AND TARGET apbr-server AND TARGET apbr)
  add_test(NAME deploy.image_runtime_libraries
           COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/check_image_libraries.py ${deploy_dir}/Dockerfile
                   $<TARGET_FILE:apbr-server> $<TARGET_FILE:apbr>)
  # The check of the check: a library's package struck from the list is reported.
  add_test(NAME deploy.image_runtime_libraries_catches_missing
           COMMAND ${APBR_PYTHON} ${CMAKE_CURRENT_SOURCE_DIR}/check_image_libraries.py --expect-missing
                   libturbojpeg0 ${deploy_dir}/Dockerfile $<TARGET_FILE:apbr-server>)
endif()
