"""`ple-jax demo`: the embedded default task end to end (what `make demo` runs)."""

from __future__ import annotations

import dataclasses

from ple_jax.demo.run import DemoConfig, format_table, run_demo


@dataclasses.dataclass(frozen=True)
class Demo:
    """The embedded default task: point-mass styles, simulated users, adapted vs unadapted (make demo); its flags are --config.* (unlike other commands) because they are the fields of ple_jax.demo.run.DemoConfig, the one config run_demo(cfg) takes in Python too, so the command and the library cannot drift apart."""

    config: DemoConfig = DemoConfig()


def run_demo_cmd(c: Demo) -> None:
    results = run_demo(c.config)
    print()
    print(format_table(results))
    print(f"\nresults: {c.config.out_dir}/results.json   plot: {c.config.out_dir}/demo.png   ({results['timings']['total_s']:.0f} s)")


COMMANDS = {"demo": (Demo, run_demo_cmd)}
