"""Records every numba compilation of this process (and of its children) for ``bench.bench_compile``.

On ``PYTHONPATH`` only in the benchmark's traced runs: when ``FINGER_COMPILE_TRACE``
names a file, each process appends one JSON line per compiled kernel signature:
kernel (module.qualname), signature, start and end [s, perf_counter], CPU seconds, process
and session id
(a detached child has a session of its own).
Exclusive times (without the kernels compiled inside) are worked out by the reader.
"""
import os

_PATH = os.environ.get("FINGER_COMPILE_TRACE")

if _PATH:
    import atexit
    import json
    import time

    _records = []
    _open = {}

    def _install():
        from numba.core import event

        class Recorder(event.Listener):
            def on_start(self, ev):
                _open[id(ev.data["dispatcher"]), str(ev.data["args"])] = (time.perf_counter(),
                                                                          time.process_time())

            def on_end(self, ev):
                d = ev.data["dispatcher"]
                key = id(d), str(ev.data["args"])
                fn = d.py_func
                start, cpu_start = _open.pop(key)
                _records.append({"kernel": f"{fn.__module__}.{fn.__qualname__}", "args": key[1],
                                 "start": start, "end": time.perf_counter(),
                                 "cpu": time.process_time() - cpu_start,
                                 "pid": os.getpid(), "sid": os.getsid(0)})

        event.register("numba:compile", Recorder())

    def _dump():
        if _records:
            with open(_PATH, "a", encoding="utf-8") as f:
                for r in _records:
                    f.write(json.dumps(r) + "\n")

    class _NumbaHook:
        """Installs the recorder as soon as numba's event module is imported (not before:
        importing numba here would change what the traced command imports)."""

        def find_spec(self, name, path=None, target=None):
            if name != "numba.core.event":
                return None
            import importlib.util
            import sys
            sys.meta_path.remove(self)
            spec = importlib.util.find_spec(name)
            run = spec.loader.exec_module

            def exec_module(module):
                run(module)
                _install()
            spec.loader.exec_module = exec_module
            return spec

    import sys
    sys.meta_path.insert(0, _NumbaHook())
    atexit.register(_dump)
