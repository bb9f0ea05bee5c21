"""Retrieval of the offline reasoner on held-apart phrasings: does a new wording of a household task
find a fitting known activity?

The phrasings below were written for this check (not taken from the benchmark, not in the knowledge
files: `tests/test_offline_retrieval.py` checks both). Each lists the known activities that would be a
right answer. Prints top-1 / top-3 hit rates, for the hand-written knowledge alone and for the
merged knowledge (hand-written + bddl), and on tasks of two clauses (`MULTI_CLAUSE`) with and
without the reasoner's `clause_match`, where a hit must also fit (a match the reasoner uses):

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

MULTI_CLAUSE: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("make a cup of coffee and bring it to the sofa", ("make coffee", "making coffee")),
    ("put the kettle on and then pour me a cuppa", ("make tea",)),
    ("wash the dishes and then dry them with a towel", ("wash the dishes", "rinsing dishes")),
    ("take the rubbish out and shut the back door", ("take out the trash", "taking trash outside")),
    ("brush my teeth and then get into bed", ("brush teeth", "bedtime routine")),
    ("feed the cat and refill its water bowl", ("feed the pet", "putting out cat food")),
    ("load the dishwasher then switch it on", ("load the dishwasher", "loading the dishwasher")),
    ("iron a shirt and hang it in the wardrobe", ("iron clothes", "ironing clothes")),
    ("run a hot bath and light a candle beside it", ("take a bath",)),
    ("water the plants and wipe their leaves", ("water the plants", "watering indoor flowers")),
    ("lay the table and call everyone to dinner", ("set the table", "setting the table")),
    ("vacuum the carpet and then move the chairs back", ("vacuum the floor", "vacuuming floors")),
)
"""Tasks of two clauses, one of which names a known activity, the other an errand around it
(written with the `clause_match` rule of the offline reasoner, so a development set for it)."""


def hit_rates(
    reasoner, phrasings=PHRASINGS, k: int = 3, fit: bool = False
) -> tuple[float, float, list[str]]:
    """(top-1 rate, top-k rate, misses) of `reasoner.retrieve` over the phrasings; with `fit`, a
    hit must also fit (match >= the reasoner's `fit_threshold`: it is used, not only ranked)."""
    known = {a.name for a in reasoner.knowledge.activities}
    least = reasoner.config.fit_threshold if fit else -1.0
    top1 = topk = 0
    misses = []
    for text, answers in phrasings:
        answers = tuple(a for a in answers if a in known)
        if not answers:
            continue
        ranked = reasoner.retrieve(text, k)
        hits = [name in answers and score >= least for name, score in ranked]
        top1 += hits[0]
        topk += any(hits)
        if not hits[0]:
            misses.append(
                f"{text!r}: {[(n, round(v, 2)) for n, v in ranked]} (want one of {list(answers)})"
            )
    n = sum(1 for _, a in phrasings if any(x in known for x in a))
    return top1 / n, topk / n, misses


def main() -> None:
    from ashita.backends.llm.knowledge import default_knowledge_path, load_knowledge
    from ashita.backends.llm.offline import OfflineConfig, OfflineReasoner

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
    kb = load_knowledge()
    for clauses in (True, False):
        r = OfflineReasoner(kb, config=OfflineConfig(clause_match=clauses))
        top1, top3, misses = hit_rates(r, MULTI_CLAUSE, fit=True)
        print(
            f"two-clause tasks, hand-written + bddl, clause_match {clauses}: top-1 and fitting "
            f"{100 * top1:.1f} %, top-3 {100 * top3:.1f} % ({len(MULTI_CLAUSE)} tasks)"
        )
        for miss in misses:
            print("   miss", miss)


if __name__ == "__main__":
    main()
