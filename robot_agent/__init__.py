"""Everything a robot carries on board: its controller, evolution, sms clustering and fitness.

`controller` maps IR readings to motor commands with an 8-10-2 MLP; `evolution` is the
(1+1)-ES that owns the genome; `clustering` builds sensori-motor states online
(epsilon-means, as the paper's Fig. 2) or at the end of an evaluation (k-means); `sms_table`
is the discovery table that travels along lineages and between robots; `fitness` holds the
registry of the four fitnesses; `agent` runs K robots' brains tick by tick, vectorised.
`node` is the Zenoh shell. No module here but `node` imports zenoh.
"""
