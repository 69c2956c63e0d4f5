#!/usr/bin/env bash
# Run HERE (not on the device machine): download the cp312 wheels that the GPU machines lack into
# .whl/ (git-ignored), for `run(carry=[".whl"], ...)`. The device image already has jax 0.11.2, flax,
# optax, numpy, pandas, matplotlib, scipy, etils, absl-py, orbax-checkpoint, pillow, jinja2.
# rerun-sdk is left out (about 40 MB of the 64 MiB carry limit): runs there warn and skip the .rrd.
set -euo pipefail
cd "$(dirname "$0")/../.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo /.whl/ >> .git/info/exclude
plat=(--platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64
      --platform manylinux2014_x86_64 --platform manylinux1_x86_64 --platform any)
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp "${plat[@]}" -d .whl \
  brax==0.14.2 mujoco==3.17.0 mujoco-mjx==3.17.0 trimesh ml-collections jaxopt tensorboardx glfw \
  hydra-core==1.3.2 omegaconf==2.3.0 mcap "$@"
# antlr4 (omegaconf's parser) ships as an sdist only: build its pure-python wheel here
python3 -m pip wheel -q --no-deps -w .whl antlr4-python3-runtime==4.9.3
du -sh .whl; ls .whl
