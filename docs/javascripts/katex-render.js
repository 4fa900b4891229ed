// Typeset the formulas that pymdownx.arithmatex (generic mode) leaves in the page:
// <span class="arithmatex">\(...\)</span> inline and <div class="arithmatex">\[...\]</div>
// displayed. KaTeX is served from the site itself (docs/javascripts/katex/).
function renderArithmatex(root) {
  root.querySelectorAll(".arithmatex").forEach(function (el) {
    var tex = el.textContent.trim();
    var display = tex.startsWith("\\[");
    if (tex.startsWith("\\(") || display) {
      tex = tex.slice(2, -2);
    }
    katex.render(tex, el, { displayMode: display, throwOnError: false });
  });
}
if (typeof document$ !== "undefined") {
  document$.subscribe(function () { renderArithmatex(document); });
} else {
  document.addEventListener("DOMContentLoaded", function () { renderArithmatex(document); });
}
