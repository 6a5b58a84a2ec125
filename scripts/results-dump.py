#!/usr/bin/env python3
"""Dumps a moldy results directory's database and artifacts as sorted text lines, leaving out what differs between
two runs of one spec on one CPU by nature (timings, timestamps, the pid and host, the git revision; autoincrement ids
are replaced by stable keys; checkpoints and dataset files by their sha256), so that two dumps are equal exactly when
the two studies computed the same results. For a change meant to keep behaviour:

    python3 scripts/results-dump.py before/results/moldy.sqlite > before.txt
    python3 scripts/results-dump.py after/results/moldy.sqlite > after.txt
    diff before.txt after.txt
"""
import sqlite3, sys, hashlib, os, glob
db = sys.argv[1]
c = sqlite3.connect(f'file:{db}?mode=ro', uri=True)
TIMING = {'seconds', 'created', 'started', 'finished', 'updated', 'submitted', 'pid', 'host', 'git_revision',
          'solve_mean', 'solve_p50', 'solve_p99', 'solve_max', 'on_time_fraction', 'moldy_version'}
model_key = {i: f'{k}#{s}' for i, k, s in c.execute('select id, job_key, seed from models')}
trial_key = {i: f'{k}#{n}' for i, k, n in c.execute('select id, job_key, number from tuning_trials')}
run_key = {i: f'run{n}' for n, (i,) in enumerate(c.execute('select id from runs order by started'))}
exp_key = {i: n for i, n in c.execute('select id, name from experiments')}
out = []
for (t,) in c.execute("select name from sqlite_master where type='table' order by name"):
    cols = [r[1] for r in c.execute(f'pragma table_info({t})')]
    for row in c.execute(f'select * from {t}'):
        fields = []
        for name, v in zip(cols, row):
            if name in TIMING:
                continue
            if name == 'id' and t in ('models', 'tuning_trials', 'runs', 'experiments', 'control_trials', 'open_loop', 'trajectories'):
                continue
            if name == 'model_id': v = model_key.get(v, v)
            if name == 'trial_id': v = trial_key.get(v, v)
            if name == 'run_id': v = run_key.get(v, v)
            if name == 'experiment_id': v = exp_key.get(v, v)
            if isinstance(v, bytes) and t == 'trajectories':
                # f32 little-endian, row-major; a column of solve times is a timing.
                import json, struct
                names = json.loads(row[cols.index('column_names')]); n = len(names)
                vals = struct.unpack(f'<{len(v)//4}f', v)
                keep = [k for k, nm in enumerate(names) if 'solve' not in nm and 'latency' not in nm]
                v = b''.join(struct.pack('<f', vals[r*n+k]) for r in range(len(vals)//n) for k in keep)
            if isinstance(v, bytes): v = 'sha256:' + hashlib.sha256(v).hexdigest()
            fields.append(f'{name}={v!r}')
        out.append(f'{t}: ' + ' '.join(fields))
root = os.path.dirname(db)
for p in sorted(glob.glob(f'{root}/models/**/*', recursive=True)):
    if os.path.isfile(p):
        out.append(f'file {os.path.relpath(p, root)} sha256:{hashlib.sha256(open(p, "rb").read()).hexdigest()}')
for p in sorted(glob.glob(f'{root}/datasets/**/*', recursive=True)):
    if os.path.isfile(p):
        out.append(f'file {os.path.relpath(p, root)} sha256:{hashlib.sha256(open(p, "rb").read()).hexdigest()}')
print('\n'.join(sorted(out)))
