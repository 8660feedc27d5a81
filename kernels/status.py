"""Layout of the status field the kernels report through (int32, STATUS_SIZE entries)."""

ERROR = 0  # bit mask of the error bits below (0 = all well)
PARTICLE = 1  # smallest index of a particle that tripped an error
CONTACTS = 2  # particle-particle contacts counted by the last force pass (each pair twice)
NEIGHBOURS_NEEDED = 3  # largest neighbour count met at the last rebuild
REBUILD = 4  # 1 when some particle moved more than half the skin since the last rebuild
STATUS_SIZE = 8

NON_FINITE = 1  # a position or velocity became NaN or infinite
OUTSIDE = 2  # a particle left the domain (escaped the shell or the neighbour grid)
NEIGHBOUR_OVERFLOW = 4  # a particle has more neighbours than the list has slots

NO_PARTICLE = 2**31 - 1
