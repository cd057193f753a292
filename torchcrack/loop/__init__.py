"""The time loop of SPEC §4: the numerical settings and the algorithms they name (settings), the batched trial step
and its acceptance (stepping), calm steps taken several at a time (ahead), the retry rules (locate) and the
recorder of series rows and snapshots.
"""
