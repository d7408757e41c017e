# Parallel jobs on one machine (hydra-joblib-launcher; pip install -e ".[sweep]"):
#   python train.py -m hydra/launcher=joblib hydra.launcher.n_jobs=4 ood.alpha=0.005,0.01 loss.beta=0.5,5
# Give each job its own share of the cores, e.g. num_threads=1 with n_jobs equal to the cores.
_target_: hydra_plugins.hydra_joblib_launcher.joblib_launcher.JoblibLauncher
n_jobs: 2
backend: null
prefer: processes
require: null
verbose: 0
timeout: null
pre_dispatch: 2*n_jobs
batch_size: auto
temp_folder: null
max_nbytes: null
mmap_mode: r
