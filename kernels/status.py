"""Layout of the status field the kernels report through (int32, STATUS_SIZE entries)."""

FLAGS = 0  # bit mask: the error bits below, plus REBUILD_DUE
PARTICLE = 1  # smallest index of a particle that tripped an error
NEIGHBOURS_NEEDED = 2  # largest neighbour count met at the last rebuild
STATUS_SIZE = 3

NON_FINITE = 1  # a position or velocity became NaN or infinite
OUTSIDE = 2  # a particle left the domain (escaped the shell or the neighbour grid)
NEIGHBOUR_OVERFLOW = 4  # a particle has more neighbours than the list has slots
OVERLAP = 8  # a contact overlapped more than the overlap guard
SPEED = 16  # a particle moved faster than the speed guard
ERRORS = NON_FINITE | OUTSIDE | NEIGHBOUR_OVERFLOW | OVERLAP | SPEED
REBUILD_DUE = 256  # some particle moved more than half the skin since the last rebuild (not an error)

NO_PARTICLE = 2**31 - 1
