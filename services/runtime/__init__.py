"""What every service process shares: the Zenoh node (:mod:`.node`), the process entry point
(:mod:`.process`), the per-run options (:mod:`.options`) and the shutdown mechanism
(:mod:`.shutdown`). It imports the ground floor and the contracts, never a service."""
