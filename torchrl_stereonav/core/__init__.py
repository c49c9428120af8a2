"""The compiled core: every per-step algorithm, written once as numba kernels over arrays.

* :mod:`~torchrl_stereonav.core.rng`: counter-based random streams (seed, stream, counter).
* :mod:`~torchrl_stereonav.core.physics`: motion, projection (eqs. 2-8), catch test, starts.
* :mod:`~torchrl_stereonav.core.statemap`: map lookup, experience lists, split triggers, the cut.
* :mod:`~torchrl_stereonav.core.tabular`: the paper's action rule, Watkins Q(lambda).
* :mod:`~torchrl_stereonav.core.loop`: the fused training loop and the greedy tests.

The TorchRL classes (:class:`~torchrl_stereonav.envs.StereoNavEnv`,
:class:`~torchrl_stereonav.transforms.HybridStateQuantizer`,
:class:`~torchrl_stereonav.tabular.TabularQ`, :class:`~torchrl_stereonav.tabular.PaperExploration`,
:class:`~torchrl_stereonav.tabular.WatkinsQLambda`, :class:`~torchrl_stereonav.statemap.SplitTrigger`)
are their adapters: they hand NumPy views of their tensors to the kernels. Users never call
kernels directly. The kernels run on the CPU and are cached on disk (numba's ``cache=True``),
so a second process pays no compile.
"""
