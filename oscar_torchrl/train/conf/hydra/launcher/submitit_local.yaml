# Jobs as local subprocesses through submitit (hydra-submitit-launcher; pip install -e ".[sweep]").
# A job stopped by SIGUSR2 (a time limit ahead, or a preemption) checkpoints its current step;
# submitit requeues it into the same run dir with resume=auto, which continues from there.
_target_: hydra_plugins.hydra_submitit_launcher.submitit_launcher.LocalLauncher
submitit_folder: ${hydra.sweep.dir}/.submitit/%j
timeout_min: 600
cpus_per_task: null
gpus_per_node: null
tasks_per_node: 1
mem_gb: null
nodes: 1
name: ${hydra.job.name}
stderr_to_stdout: false
