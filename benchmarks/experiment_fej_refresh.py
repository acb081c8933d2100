import sys, time
import numpy as np
from phalanx.scenario import load_scenario
from phalanx.simulation.run import simulate
seeds = range(int(sys.argv[1]), int(sys.argv[2]))
stds = [None if a == "none" else float(a) for a in sys.argv[3:]]
base = load_scenario("crater")
for std in stds:
    opts = {} if std is None else {"first_estimate_refresh_std_m": std}
    sc = base.model_copy(update={"estimator": base.estimator.model_copy(update={"options": opts})})
    joint, rover, rmse, t0 = [], [], [], time.time()
    for seed in seeds:
        res = simulate(sc, seed=seed)
        f, tr = res.output.final, res.truth
        err = (tr.node_xy[np.array(f.node_ids)] - f.node_xy).ravel()
        joint.append(float(err @ np.linalg.solve(f.map_cov, err)))
        rover.append(res.metrics.nees_rover_mean if hasattr(res.metrics, "nees_rover_mean") else np.nan)
        rmse.append(res.metrics.node_rmse_m)
    print(std, "joint", np.round(joint, 1).tolist(), "median", round(float(np.median(joint)), 1),
          "node rmse med", round(float(np.median(rmse)), 3), f"{time.time()-t0:.0f}s", flush=True)
