"""Speed measurements of mjrescue, in one package: ``mjrescue bench`` and every script
behind ``docs/benchmarks.md``, ``docs/physics_split.md``, ``docs/formation_worlds.md``,
``docs/mutation.md`` and the GPU check.

=====================  ============================================================
module                 what
=====================  ============================================================
:mod:`.suite`          ``mjrescue bench``: the sections in fresh processes, their keys
                       (its docstring), ``metrics.json``, ``bench.md``, the goals
:mod:`.timing`         the measuring tools the sections share
:mod:`.formation`      section ``formation``
:mod:`.vecenv`         sections ``batched``, ``vmas``, ``ppo``; the physics floor
:mod:`.peers`          section ``train``: ``mjrescue train`` against SB3 + SuperSuit
:mod:`.interleave`     two checkouts' sections one after the other, merged (a before column)
:mod:`.tasks`          sections ``tabular``, ``city``, ``render``
:mod:`.doc`            ``docs/benchmarks.md`` from run folders
:mod:`.repeats`        the ``formation`` section again in fresh processes (its spread)
:mod:`.gpu_check`      the Warp backend against VMAS on one GPU, and PPO on it
:mod:`.physics_split`  the formation step's MuJoCo splits against the study's eq. 3.1
:mod:`.worlds`         FC's success in the formation study's random worlds
:mod:`.profiling`      cProfile of the formation step and of a batched step
:mod:`.scaling`        copies and city-size scaling tables
:mod:`.rescue_episode` rescue-city episode timings
:mod:`.mutation`       ``make mutation``: cosmic-ray scores of the core modules
=====================  ============================================================

Why one package, and why ``benchmarks/`` still has files: the code lived in two places
(``train/bench.py`` behind ``mjrescue bench``, scripts in ``benchmarks/`` that imported
its private helpers and were loaded by file path in the tests). Here it is installed
with the project, imported by the tests as any module, held to the layer and import
checks of ``tests/platform/test_layout.py`` (it is in ``train``, the top layer: it drives envs,
agents and the trainer), and each module stays under 800 lines. ``benchmarks/`` keeps
one thin entry script per command (``python benchmarks/write_doc.py ...`` calls
:func:`mjrescue.train.bench.doc.main`; ``tests/platform/test_bench.py`` checks that each is only
that), because the commands recorded in committed pages and in other modules'
docstrings name those paths and must stay runnable as written; beside them stay the
shell scripts that prepare an environment first (``gpu_check.sh``, ``bench_before.sh``)
and the hand-written ``mutation/verdicts.toml``. Run any module directly with
``python -m mjrescue.train.bench.<module>``; ``python -m mjrescue.train.bench`` is
``mjrescue bench``.
"""

from .formation import bench_formation
from .suite import GOALS, SUITE, exit_code, gpu_check_figures, main, markdown, run, run_section
from .timing import copy_steps_per_s, mpe2_simple_spread

__all__ = ["GOALS", "SUITE", "bench_formation", "copy_steps_per_s", "exit_code",
           "gpu_check_figures", "main", "markdown", "mpe2_simple_spread", "run", "run_section"]
