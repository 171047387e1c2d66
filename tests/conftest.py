import os

import jaxlib

# The CPU code generator that impactsim's own programs use on jaxlib 0.10
# (`impactsim.compiler`), here for every program a test compiles: the suite is bound by
# XLA compilation and compiles ~1/3 faster, and the oracles check the generator that the
# package's programs run on. Newer jaxlib has only one generator (and aborts on the flag).
if tuple(int(p) for p in jaxlib.__version__.split(".")[:2]) < (0, 11):
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_cpu_use_fusion_emitters" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} --xla_cpu_use_fusion_emitters=false".strip()

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)
