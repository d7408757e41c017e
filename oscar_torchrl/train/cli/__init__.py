"""The command line's edge: the Hydra entry (:mod:`.entry`), its callback that guards the run dir
before Hydra writes into it (:mod:`.hydra_callbacks`), the config groups stored from the
registries (:mod:`.config_groups`) and a multirun's sweep checks (:mod:`.sweep_keys`)."""
