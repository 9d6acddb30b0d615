"""The way to robots: robot profiles and tasks, the shared observation builder, export and a numpy runtime,
the safety filter, links (sim, rosbridge) and deployment with supervisor interventions.

``r2bc.robot.runtime`` imports numpy only; nothing here imports torch at package import.
"""
