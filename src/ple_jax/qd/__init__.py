"""Quality-diversity datasets (map_elites.py: QDax MAP-Elites over a behaviour policy, D4RL-layout export)."""
