"""Algorithm 1, top to bottom: the trainer (:mod:`.trainer`), its phases before training
(:mod:`.phases`: D and the evaluation), the checks and outputs before phase 1 (:mod:`.preflight`)
and the gradient steps (:mod:`.loop`)."""
