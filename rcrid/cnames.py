"""Names that become C identifiers (controller cores, plant FMUs): the reserved words of C99
that no generated name may take."""

from __future__ import annotations

__all__ = ["C_KEYWORDS"]

#: the keywords of C99 (ISO/IEC 9899:1999, 6.4.1)
C_KEYWORDS = frozenset("""auto break case char const continue default do double else enum
extern float for goto if inline int long register restrict return short signed sizeof static
struct switch typedef union unsigned void volatile while _Bool _Complex _Imaginary""".split())
