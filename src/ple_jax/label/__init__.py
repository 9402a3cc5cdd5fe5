"""The labelling app (`ple-jax label`): a local web page where people label query pairs of trajectories,
write down their criterion, get their own adapted planner, and judge blind samples in a survey; plus
simulated people that use the same HTTP API. See docs/LABELLING.md.

    store.py     SQLite (WAL, one transaction per label): users, tokens, pairs, choices, criteria, adaptations,
                 survey, undone labels, instructions read; the whole study as one document
    render.py    MuJoCo forward kinematics on the CPU -> capsule segments the page draws on a canvas
    backend.py   dataset + checkpoint: pairs, adaptation (adapt/), generation (diffusion/), survey items
    access.py    who may do what: participants' secret links (hashes stored), the experimenter token; Host,
                 Origin/Referer and Content-Type checks against DNS rebinding and cross-site requests
    server.py    Flask API + static pages; LabelServer runs it on a background thread
    people.py    simulated people: criterion + utility over gait features, Bradley–Terry answers
    simulate.py  drive simulated people through the HTTP API and report utilities per survey method
    survey.py    the survey figure (matplotlib)
"""
