"""The experiment scripts' helpers: ``benchmarks/common.py``, loaded by its path and re-exported.

One implementation for both directories, so an experiment's hardware record (cores, load, CPU
model, versions, the MJX machine-speed calibration) is the benchmarks' record, field for field.
The scripts are not a package: ``python experiments/x.py`` puts experiments/ (not the repo
root) on sys.path, so this module loads its sibling directory's file with importlib instead of
editing sys.path. Import it as ``import common`` (``tests/experiment_scripts.py`` does the same
for the tests, which load the scripts by path).
"""
import importlib.util
import pathlib

_PATH = pathlib.Path(__file__).resolve().parents[1] / "benchmarks" / "common.py"
_spec = importlib.util.spec_from_file_location("pgjax_benchmarks_common", _PATH)
_impl = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_impl)

hardware_record = _impl.hardware_record
hardware_line = _impl.hardware_line
start_record = _impl.start_record
machine_speed = _impl.machine_speed
print_table = _impl.print_table
markdown_table = _impl.markdown_table
pyplot = _impl.pyplot
use_compilation_cache = _impl.use_compilation_cache
setting_value = _impl.setting_value
emit_json = _impl.emit_json
run_resumable = _impl.run_resumable
check_interrupted = _impl.check_interrupted
pgjax_run = _impl.pgjax_run
load_runs = _impl.load_runs
write_json_atomic = _impl.write_json_atomic
stats_seed = _impl.stats_seed
bare_scan_timing = _impl.bare_scan_timing
loadavg = _impl.loadavg
CompileClock = _impl.CompileClock

# ``benchmarks/results.provenance`` (the command line and git commit a JSON record carries), loaded
# the same way so that experiments and benchmarks record it field for field.
_rspec = importlib.util.spec_from_file_location(
    "pgjax_benchmarks_results", _PATH.with_name("results.py"))
_results = importlib.util.module_from_spec(_rspec)
_rspec.loader.exec_module(_results)
provenance = _results.provenance
