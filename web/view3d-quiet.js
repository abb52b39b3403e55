// Loaded inside viser's page (the 3D view's frame; the /viser/ proxy adds this one script tag to viser's
// index.html). Viser shows a "Software WebGL rendering detected" card (a Mantine notification) over a
// quarter of the view on a machine without a GPU: it is removed as it appears, from within the frame,
// so that it works whatever the frame's origin (the panel puts the frame on another site than the page,
// docs/panel.md). Viser's own connection state (its title bar) stays. Each removal is told to the panel
// (postMessage {softpneu: "view3d-card"}: it counts them, window.softpneu.view3dCards).
(function () {
  "use strict";
  const TITLES = ["Software WebGL rendering detected"];
  window.__softpneuCards = 0;
  function sweep() {
    for (const el of document.querySelectorAll(".mantine-Notification-root, [class*='Notification-root']")) {
      if (!TITLES.some((t) => (el.textContent || "").includes(t))) continue;
      const box = el.closest(".mantine-Notifications-notification, [class*='Notifications-notification']") || el;
      box.remove();
      window.__softpneuCards++;
      try { window.parent.postMessage({ softpneu: "view3d-card", title: TITLES[0] }, "*"); } catch (e) { /* no parent */ }
    }
  }
  function watch() {
    new MutationObserver(sweep).observe(document.body, { childList: true, subtree: true });
    sweep();
  }
  if (document.body) watch(); else document.addEventListener("DOMContentLoaded", watch);
})();
