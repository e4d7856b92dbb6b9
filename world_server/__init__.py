"""The world: arenas, pymunk physics, vectorised infra-red sensors, and the `World` core.

`arena` loads mazes (Lehman & Stanley's medium and hard, or a custom JSON file), closes the
small gaps of the raw files and computes the outer wall and the metric cell grid. `physics`
resolves disc-wall and disc-disc contacts with pymunk for all robots in one space. `sensors`
casts every robot's 8 rays against every wall (and, in a shared arena, every other robot) in
one numpy computation. `world` puts them together behind ``reset`` and ``step``; `trace`
records what each robot visited during an evaluation. `node` is the Zenoh shell.
"""
