#!/usr/bin/env bash
# Installs a single-node Slurm (Debian's slurm-wlm: slurmctld, slurmd and
# the client commands) and munge, the authentication daemon Slurm needs,
# for the jobs tests (docs/jobs.md). Skips when already installed. Runs as
# root, as CI does.
#
# The version comes from the package database, never from `sbatch
# --version`: before tests/slurm/start-slurm.sh has written slurm.conf,
# every Slurm client looks its configuration up through DNS SRV and exits
# fatally, which stopped `.ci/run` on every never-installed machine.
set -euo pipefail
version() { dpkg-query -W -f '${Version}' slurm-wlm 2>/dev/null; }
need=()
for bin in sbatch squeue scancel sinfo srun slurmctld slurmd munged; do
    command -v "$bin" >/dev/null 2>&1 || need+=("$bin")
done
if [ ${#need[@]} -eq 0 ]; then
    echo "slurm: already installed (slurm-wlm $(version || echo 'not from a package'))" >&2
    exit 0
fi
echo "slurm: installing (missing: ${need[*]})" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -q >&2
apt-get install -y -q --no-install-recommends slurm-wlm munge >&2
echo "slurm: installed slurm-wlm $(version)" >&2
