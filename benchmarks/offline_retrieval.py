"""Retrieval of the offline reasoner on held-apart phrasings: does a new wording of a household task
find a fitting known activity?

The phrasings below were written for this check (not taken from the benchmark, not in the knowledge
files: `tests/test_offline_retrieval.py` checks both). Each lists the known activities that would be a
right answer. Prints top-1 / top-3 hit rates, for the hand-written knowledge alone and for the
merged knowledge (hand-written + bddl):

    python benchmarks/offline_retrieval.py
"""

from __future__ import annotations

PHRASINGS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("wash up the pots and pans", ("wash the dishes", "rinsing dishes", "washing pots and pans")),
    ("stack the dirty plates in the dishwasher", ("load the dishwasher", "loading the dishwasher")),
    ("put the shopping away in the cupboards", ("put away groceries", "putting shopping away")),
    ("whip up some scrambled eggs", ("make breakfast", "cook eggs")),
    ("get a cup of tea going", ("make tea", "make iced tea", "make green tea latte")),
    ("fix myself a quick espresso", ("make coffee", "making coffee", "brewing coffee")),
    ("empty the bins", ("take out the trash", "emptying trash cans", "taking trash outside")),
    ("sweep up the kitchen floor", ("sweeping floors", "vacuum the floor", "mop the floor")),
    ("give the loo a scrub", ("clean the bathroom", "cleaning toilet", "cleaning bathrooms")),
    ("rinse off under the shower", ("take a shower",)),
    ("soak in a warm bath", ("take a bath",)),
    ("clean my teeth", ("brush teeth",)),
    ("change the sheets on the bed", ("change the bed sheets", "making the bed", "make the bed")),
    ("put fresh linen on the bed", ("change the bed sheets", "making the bed", "make the bed")),
    ("hang the washing out to dry", ("hanging clothes on clothesline", "hanging clothes")),
    ("throw a load in the washer", ("wash clothes", "doing laundry")),
    ("iron my work shirt", ("iron clothes", "ironing clothes")),
    ("fold up the freshly washed clothes", ("fold and put away clothes", "folding clean laundry")),
    (
        "put the kids' toys away",
        ("picking up toys", "putting away toys", "collecting childrens toys"),
    ),
    ("watch a film on the telly", ("watch TV",)),
    ("curl up with a novel", ("read a book",)),
    ("give the kitten its dinner", ("feed the pet", "putting out cat food")),
    ("water the flowers on the windowsill", ("water the plants", "watering indoor flowers")),
    ("wipe the windows down", ("clean the windows", "cleaning windows", "washing windows")),
    (
        "dust the shelves in the lounge",
        ("dust the furniture", "dust houseplants", "sorting books on shelf"),
    ),
    ("lay the table for dinner", ("set the table", "setting the table")),
    (
        "clear the plates after we eat",
        ("clear the table", "clearing table after dinner", "cleaning up plates and food"),
    ),
    ("heat up last night's leftovers", ("reheat leftovers",)),
    ("make a packed lunch for school", ("pack a lunch",)),
    ("bake a birthday cake", ("bake a cake",)),
    ("make a ham sandwich", ("make a sandwich",)),
    ("join a video meeting", ("make a video call",)),
    ("print out the report", ("print documents",)),
    ("answer emails at my desk", ("work at the desk",)),
    ("tidy up the lounge", ("tidy the living room", "tidying living room")),
    ("get the spare room ready for a guest", ("setting up bedroom for guest", "entertain guests")),
    ("lock up before going out", ("leave the house",)),
    ("open the windows to let fresh air in", ("air out the room", "opening windows")),
    ("replace a blown bulb", ("change a light bulb", "changing light bulbs")),
    ("get rid of the ice build-up in the freezer", ("defrosting freezer",)),
)


def hit_rates(reasoner, phrasings=PHRASINGS, k: int = 3) -> tuple[float, float, list[str]]:
    """(top-1 rate, top-k rate, misses) of `reasoner.retrieve` over the phrasings."""
    known = {a.name for a in reasoner.knowledge.activities}
    top1 = topk = 0
    misses = []
    for text, answers in phrasings:
        answers = tuple(a for a in answers if a in known)
        if not answers:
            continue
        got = [name for name, _ in reasoner.retrieve(text, k)]
        top1 += got[0] in answers
        topk += any(g in answers for g in got)
        if got[0] not in answers:
            misses.append(f"{text!r}: {got} (want one of {list(answers)})")
    n = sum(1 for _, a in phrasings if any(x in known for x in a))
    return top1 / n, topk / n, misses


def main() -> None:
    from ashita.backends.llm.knowledge import default_knowledge_path, load_knowledge
    from ashita.backends.llm.offline import OfflineReasoner

    for label, kb in (
        ("hand-written", load_knowledge(default_knowledge_path())),
        ("hand-written + bddl", load_knowledge()),
    ):
        r = OfflineReasoner(kb)
        top1, top3, misses = hit_rates(r)
        print(
            f"{label}: {len(kb.activities)} activities, top-1 {100 * top1:.1f} %, top-3 {100 * top3:.1f} %"
        )
        for miss in misses:
            print("   miss", miss)


if __name__ == "__main__":
    main()
