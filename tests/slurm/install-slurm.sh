#!/usr/bin/env bash
# Installs a single-node Slurm (Debian's slurm-wlm: slurmctld, slurmd and
# the client commands) and munge, the authentication daemon Slurm needs,
# for the jobs tests (docs/jobs.md). Skips when already installed. Runs as
# root, as CI does.
set -euo pipefail
need=()
for bin in sbatch squeue scancel sinfo srun slurmctld slurmd munged; do
    command -v "$bin" >/dev/null 2>&1 || need+=("$bin")
done
if [ ${#need[@]} -eq 0 ]; then
    echo "slurm: already installed ($(sbatch --version))" >&2
    exit 0
fi
echo "slurm: installing (missing: ${need[*]})" >&2
export DEBIAN_FRONTEND=noninteractive
apt-get update -q >&2
apt-get install -y -q --no-install-recommends slurm-wlm munge >&2
sbatch --version >&2
