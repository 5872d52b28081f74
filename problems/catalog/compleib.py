"""The 37 COMPleib plants (`problems.compleib`), one problem each, named as COMPleib names them.

Built on first use: listing names samples nothing, and ``bench list`` reads their sizes from the data
files (``SUMMARIES``).
"""

from problems.compleib import problem_factories, problem_summaries

ENTRIES = problem_factories()
SUMMARIES = problem_summaries()
