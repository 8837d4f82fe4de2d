"""A multi-process collector kept alive until the interpreter exits lets the process exit once shut down."""

import subprocess
import sys
import textwrap

SCRIPT = textwrap.dedent("""
    import gc
    from torchrl.envs import GymEnv
    from cc_torchrl.data import make_collector, shutdown_collector
    from cc_torchrl.modules import make_deterministic_actor

    def make_env():
        return GymEnv("Pendulum-v1")

    class Holder:
        pass

    if __name__ == "__main__":
        actor = make_deterministic_actor(3, make_env().action_spec, hidden_sizes=[8])
        collector = make_collector("async", make_env, actor, frames_per_batch=20, total_frames=40)
        schemes = dict(collector._weight_sync_schemes)
        assert list(schemes) == ["policy"], schemes  # where TorchRL keeps the schemes it was given
        shutdown_collector(collector, timeout=3)
        assert all(scheme._is_shutdown for scheme in schemes.values())
        # alive until the interpreter's last garbage collection, in a reference cycle, as a traceback's
        # frames keep it (without the schemes' shutdown, their __del__ then hangs the exit: checked by hand)
        gc.disable()
        holder = Holder()
        holder.me, holder.collector = holder, collector
        del holder, collector, schemes
        print("shut down", flush=True)
""")


def test_an_async_collector_alive_at_exit_does_not_hang_the_process(tmp_path):
    script = tmp_path / "keep_alive.py"
    script.write_text(SCRIPT)
    # the scheme's __del__ at exit used to start a queue's feeder thread, which never started: the collector
    # here stops before its first batch, as a signal during start-up stops a run
    result = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120,
                            env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin", "PYTHONPATH": str(sys.path[0])})
    assert result.returncode == 0, result.stderr[-3000:]
    assert result.stdout.strip() == "shut down"
